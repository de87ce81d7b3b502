"""What a report page may load and run: its own style, its images, and one script, the print
button's (allowed by its hash). The same headers for the REST routes and the console's copies.
"""

from __future__ import annotations

import base64
import hashlib

#: the one script of a report page: the "Print / save as PDF" button calls the browser's print
PRINT_SCRIPT = 'document.getElementById("print").addEventListener("click",()=>window.print())'
_PRINT_HASH = base64.b64encode(hashlib.sha256(PRINT_SCRIPT.encode("utf-8")).digest()).decode("ascii")

#: What a report page may load: its own inline style, data: images and the print button's
#: script, nothing else (no other script, no frame, no form); with linked figures also this
#: server's images.
REPORT_CSP = (f"default-src 'none'; img-src data:; style-src 'unsafe-inline'; "
              f"script-src 'sha256-{_PRINT_HASH}'; frame-ancestors 'none'; form-action 'none'")
LINKED_REPORT_CSP = REPORT_CSP.replace("img-src data:", "img-src 'self' data:")


def page_headers(*, inline: bool) -> dict[str, str]:
    """The security headers of a report page (figures embedded when `inline`)."""
    return {"Content-Security-Policy": REPORT_CSP if inline else LINKED_REPORT_CSP,
            "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"}
