"""Every request the pages make has a timeout (issue 14: one hung request must not stop the
polling for good): each ``fetch(`` in web/ passes an ``AbortSignal``."""

from __future__ import annotations

import re
from pathlib import Path

WEB = Path(__file__).resolve().parents[2] / "web"
FETCH = re.compile(r"\bfetch\(")


def _call_text(source: str, start: int) -> str:
    """The text of the call that opens at ``start`` (to its closing parenthesis)."""
    depth = 0
    for i in range(start, len(source)):
        if source[i] == "(":
            depth += 1
        elif source[i] == ")":
            depth -= 1
            if depth == 0:
                return source[start:i + 1]
    return source[start:]


def _init_objects(source: str) -> dict[str, str]:
    """``const NAME = { ... }`` objects of a file, by name (a fetch may pass one as its init)."""
    out = {}
    for m in re.finditer(r"const (\w+) = \{", source):
        depth = 0
        for i in range(m.end() - 1, len(source)):
            depth += {"{": 1, "}": -1}.get(source[i], 0)
            if depth == 0:
                out[m.group(1)] = source[m.start():i + 1]
                break
    return out


def test_every_fetch_of_the_pages_has_a_timeout() -> None:
    files = sorted(WEB.rglob("*.js"))
    assert files, "no JavaScript under web/?"
    missing = []
    for path in files:
        source = path.read_text()
        inits = _init_objects(source)
        for m in FETCH.finditer(source):
            call = _call_text(source, m.end() - 1)
            args = call[1:-1].split(",", 1)
            init = args[1].strip() if len(args) > 1 else ""
            text = inits.get(init, init)
            if "signal" not in text:
                line = source.count("\n", 0, m.start()) + 1
                missing.append(f"{path.relative_to(WEB)}:{line}: fetch{call[:60]}")
    assert not missing, "fetch without a timeout signal:\n" + "\n".join(missing)
