"""The exceptions the command line turns into exit statuses."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the command line or its inputs: printed as one line (``ans-debit: error: ...``), exit 2."""


class Terminated(BaseException):
    """SIGTERM arrived: handled like Ctrl-C (the summary of what is finished is written), exit 143."""

    def __init__(self, signum: int = 15):
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum
