"""A session's goal: what the session aims at, in the therapist's words ("reach 5 cm further
forward than last week"), one line of free text shown on the console and the report.

`clean_goal` is the one rule, for the REST routes (`Goal`, a pydantic type) and the console's
form alike: every control character (tab, line break, the C0 and C1 ranges, DEL, the Unicode
line and paragraph separators) becomes a space, runs of white space become one space, the ends
are trimmed; a lone surrogate becomes U+FFFD. What is left may be at most `MAX_GOAL_CHARS`
characters (a longer one is refused, never cut); nothing left means no goal (None).
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, Field
from pydantic_core import PydanticCustomError

#: most characters a goal may have once cleaned
MAX_GOAL_CHARS = 300
#: most characters a goal may be sent with (white space is squeezed before the limit above)
MAX_GOAL_INPUT_CHARS = 4 * MAX_GOAL_CHARS

_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_SURROGATE = re.compile("[\ud800-\udfff]")


def clean_goal(text: str | None) -> str | None:
    """`text` as a goal is kept: one line without control characters, or None when it is empty
    or None (see the module doc). Raises ValueError (pydantic's PydanticCustomError, so a route
    answers the message as it is) when it has more than MAX_GOAL_CHARS characters once
    cleaned."""
    if text is None:
        return None
    line = " ".join(_CONTROL.sub(" ", _SURROGATE.sub("\ufffd", str(text))).split())
    if len(line) > MAX_GOAL_CHARS:
        raise PydanticCustomError("goal_too_long", "at most {most} characters; this one has "
                                  "{count}: say it shorter",
                                  {"most": MAX_GOAL_CHARS, "count": len(line)})
    return line or None


#: a goal as the REST routes take it: a string (or null: none), cleaned by `clean_goal`
Goal = Annotated[str | None, Field(max_length=MAX_GOAL_INPUT_CHARS, description=(
    f"what the session aims at, one line in the therapist's words (at most {MAX_GOAL_CHARS} "
    "characters once control characters and runs of white space became one space; empty or "
    "null: none), e.g. \"reach 5 cm further forward than last week\"")),
    AfterValidator(clean_goal)]

__all__ = ["Goal", "MAX_GOAL_CHARS", "MAX_GOAL_INPUT_CHARS", "clean_goal"]
