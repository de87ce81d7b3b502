"""The console's reach form without a browser: a start point and six extents in cm and a top hand
speed in cm/s read into the `Reach` the therapy service takes, what the form shows of a stored
one, refusals naming the form's field, and the patient's line with the reach in words."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.therapy.reach import Reach
from web import words
from web.therapy_form import (DEFAULT_EXTENT_CM, FormError, ReachForm, point_text_cm, reach_form,
                              reach_from_form)
from web.therapy_patients import patient_text

TYPED = ReachForm("50, 0, 40", ("15", "5", "10", "10", "12", "5"), "20")
REACH = Reach(start_cm=(50, 0, 40), forward_cm=15, back_cm=5, left_cm=10, right_cm=10, up_cm=12,
              down_cm=5, top_speed_cm_s=20)


def test_the_reach_as_typed_is_the_services_reach_in_cm() -> None:
    assert reach_from_form(TYPED) == REACH
    # as a therapist types: decimal commas (not in the point: commas part its numbers), units,
    # a minus sign, brackets
    typed = ReachForm("(52.5; \u22123; 41)", ("15 cm", "5", "7,5", "10", "12", "0"), "12,5 cm/s")
    reach = reach_from_form(typed)
    assert reach.start_cm == (52.5, -3.0, 41.0) and reach.left_cm == 7.5 and reach.down_cm == 0
    assert reach.top_speed_cm_s == 12.5
    # no start point: no reach (the engineer's joint ranges are used)
    assert reach_from_form(ReachForm("  ", TYPED.extents_cm, "20")) is None


@pytest.mark.parametrize("change, field", [
    (dict(start_cm="50, 0"), words.START_LABEL),
    (dict(start_cm="500, 0, 40"), words.START_LABEL),
    (dict(extents_cm=("15", "-1", "10", "10", "12", "5")), words.EXTENT_LABELS["back"]),
    (dict(extents_cm=("15", "5", "10", "10", "60", "5")), words.EXTENT_LABELS["up"]),
    (dict(extents_cm=("far", "5", "10", "10", "12", "5")), words.EXTENT_LABELS["forward"]),
    (dict(top_speed_cm_s="0"), words.HAND_SPEED_LABEL),
    (dict(top_speed_cm_s="500"), words.HAND_SPEED_LABEL),
])
def test_a_bad_reach_is_refused_naming_the_forms_field(change: dict, field: str) -> None:
    values = {"start_cm": TYPED.start_cm, "extents_cm": TYPED.extents_cm,
              "top_speed_cm_s": TYPED.top_speed_cm_s} | change
    with pytest.raises(FormError) as err:
        reach_from_form(ReachForm(**values))
    assert err.value.field == field and err.value.message.startswith(f"{field}: ")


def test_the_form_shows_a_stored_reach_and_a_new_patients_defaults() -> None:
    shown = reach_form(REACH)
    assert shown == ReachForm("50, 0, 40", ("15", "5", "10", "10", "12", "5"), "20")
    assert reach_from_form(shown) == REACH                   # shown and saved unchanged: the same
    new = reach_form(None)
    assert new.start_cm == "" and new.extents_cm == (f"{DEFAULT_EXTENT_CM:g}",) * 6
    # the button: the hand's position now (m) as the start point's text (cm)
    assert point_text_cm(np.array([0.5023, -0.0, 0.40149])) == "50.2, 0, 40.1"


def test_the_patients_line_says_the_reach_in_cm_and_the_joint_ranges_for_the_engineer() -> None:
    D = math.pi / 180
    patient = {"notes": "", "reach": REACH, "exercises": [], "session": None,
               "limits": {"lower": [-10 * D] * 7, "upper": [10 * D] * 7,
                          "max_velocity": [20 * D] * 7}}
    text = patient_text(patient, [f"joint {j + 1}" for j in range(7)])
    assert ("Reach: 15 cm forward, 5 cm back, 10 cm left, 10 cm right, 12 cm up, 5 cm down of the "
            "start point (50, 0, 40) cm; top hand speed 20 cm/s.") in text
    assert "Joint ranges (deg): joint 1 -10 to 10" in text
    assert "Reach:" not in patient_text(dict(patient, reach=None), [f"joint {j + 1}" for j in range(7)])
