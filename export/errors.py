"""The one error type of fhtp.export: its message is the one line the CLI prints."""
from __future__ import annotations

from fhtp.runtime.errors import FhtpError


class ExportError(FhtpError, ValueError):
    """Export or verification cannot go on; the message names the file or option and what is wrong."""
