"""Secrets never reach a log line, and a client's text cannot forge one: a filter on the
daemon's log handler that blanks secrets and escapes control characters.

uvicorn logs every WebSocket it accepts with its query string (``"WebSocket
/ws/events?token=…" [accepted]``), and an access log would do the same for download links. The
filter rewrites each record's final text: the access token itself wherever it appears (plain
or percent-encoded), and the value of any ``token=`` parameter, ``Bearer`` credential or
``cdmsense_token`` cookie, right or wrong.

Text from clients reaches log lines (a NATS e-stop's ``by``, a label, a path): a newline in it
would start a line that looks like the daemon's own, and an ANSI escape would rewrite a
terminal. So a record's message is one line: CR, LF and the other control characters but the
tab are written as escapes (``\\n``, ``\\x1b``). A traceback (``exc_text``) keeps its lines.
"""

from __future__ import annotations

import logging
import re
from urllib.parse import quote

MASK = "***"
_PATTERNS = (
    re.compile(r"(?i)((?:[?&;]|\b)token=)[^&\s\"'#]+"),
    re.compile(r"(?i)(\bbearer\s+)[^\s\"',;]+"),
    re.compile(r"(?i)(\bcdmsense_token=)[^\s\"';]+"),
    re.compile(r"(?i)(\bx-cdmsense-token['\"]?\s*[:=,]\s*['\"]?)[^\s\"',;)]+"),
)


_CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")


def one_line(text: str) -> str:
    """``text`` with its control characters (but the tab) escaped: one line, no terminal codes."""
    return _CONTROL.sub(lambda m: repr(m.group(0))[1:-1], text)


class SecretScrubber(logging.Filter):
    """Blanks secrets in every record that passes the handler it is attached to."""

    def __init__(self) -> None:
        super().__init__()
        self._secrets: list[str] = []

    def add_secret(self, secret: str) -> None:
        for form in {secret, quote(secret, safe=""), quote(secret)}:
            if form and form not in self._secrets:
                self._secrets.append(form)
        self._secrets.sort(key=len, reverse=True)

    def scrub(self, text: str) -> str:
        for secret in self._secrets:
            text = text.replace(secret, MASK)
        for pattern in _PATTERNS:
            text = pattern.sub(lambda m: m.group(1) + MASK, text)
        return text

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        cleaned = one_line(self.scrub(message))
        if record.exc_info and not record.exc_text:
            record.exc_text = logging.Formatter().formatException(record.exc_info)
        if record.exc_text:
            record.exc_text = self.scrub(record.exc_text)
        if record.stack_info:
            record.stack_info = self.scrub(record.stack_info)
        if cleaned != message or record.args:
            record.msg, record.args = cleaned, None
        return True


def install(handler: logging.Handler) -> SecretScrubber:
    """Attach a scrubber to ``handler`` (it sees every record propagated to it) and return it."""
    scrubber = SecretScrubber()
    handler.addFilter(scrubber)
    return scrubber
