"""The log filter that keeps the token out of every line."""

from __future__ import annotations

import io
import logging

from cdmsense.logsafety import install

TOKEN = "s3cret+token/with=odd~chars-0123"


def logged(*records: tuple[str, tuple[object, ...]], exc: bool = False) -> str:
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("%(name)s: %(message)s"))
    install(handler).add_secret(TOKEN)
    logger = logging.getLogger("test.logsafety")
    logger.propagate = False
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        for msg, args in records:
            if exc:
                try:
                    raise ValueError(f"bad {TOKEN}")
                except ValueError:
                    logger.exception(msg, *args)
            else:
                logger.info(msg, *args)
    finally:
        logger.removeHandler(handler)
    return stream.getvalue()


def test_the_token_and_any_token_value_are_blanked() -> None:
    from urllib.parse import quote

    text = logged(
        ('%s - "WebSocket %s" [accepted]', ("127.0.0.1:5", f"/ws/events?token={TOKEN}")),
        ('"WebSocket %s"', (f"/ws/shape?x=1&token={quote(TOKEN, safe='')}",)),
        ("GET /api/status?token=some-wrong-token-1234 200", ()),
        ("header Authorization: Bearer another-wrong-one", ()),
        ("cookie cdmsense_token=cookie-value-xyz; other=1", ()),
        (f"plain {TOKEN} in a message", ()),
    )
    for secret in (TOKEN, quote(TOKEN, safe=""), "some-wrong-token-1234", "another-wrong-one",
                   "cookie-value-xyz"):
        assert secret not in text, text
    assert '"WebSocket /ws/events?token=***" [accepted]' in text
    assert "other=1" in text and "x=1" in text


def test_exceptions_are_blanked_too() -> None:
    text = logged(("failed for %s", ("a client",)), exc=True)
    assert TOKEN not in text and "ValueError: bad ***" in text


def test_a_clients_text_cannot_forge_a_line_or_a_terminal_code() -> None:
    forged = "ops\n2026-12-17 07:00:00,000 INFO    cdmsense.estop: e-stop reset\r\x1b[2K"
    text = logged(("e-stop by %s", (forged,)))
    assert text.count("\n") == 1, text  # the record's own line end only
    assert "\x1b" not in text and "\r" not in text
    assert "by ops\\n2026-12-17" in text and "\\x1b[2K" in text
    assert logged(("a\tb", ())) == "test.logsafety: a\tb\n"  # a tab stays a tab


def test_a_traceback_keeps_its_lines() -> None:
    text = logged(("failed for %s", ("a client",)), exc=True)
    assert "Traceback (most recent call last):\n" in text
