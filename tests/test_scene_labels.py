"""The 3D view's labels never print on top of each other: the rule that places a preview's label
(`web.scene.label_position`) against the centre posture's label, for the designer's usual shapes
(circles, lines and figure-eights of the sizes a therapist types, in every plane, around the
centre posture and the form's default centre), checked in metres, not pixels."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from motions.exercises.spec import parse_exercise, task_path
from motions.library import load_library
from web.scene import (CENTRE_LABEL_LIFT_M, LABEL_GAP_M, LABEL_HEIGHT_M, LABEL_LIFT_M,
                       label_position)

#: a label's box is its line (about 1.2 times the text's height) and a margin of 0.2 of it
LABEL_BOX_M = 1.2 * 1.2 * LABEL_HEIGHT_M


def _centre_posture() -> np.ndarray:
    """The centre posture's hand (3,) m, as the console marks it (`LibraryView.centre_position`)."""
    library = load_library("iiwa")
    entry = next(library.get(n) for n in library.names if library.get(n).kind == "posture")
    return np.asarray(entry.task_path(count=1), dtype=np.float64).reshape(-1, 3)[0]


CENTRE = _centre_posture()
CENTRE_LABEL = CENTRE + (0.0, 0.0, CENTRE_LABEL_LIFT_M)


def _shapes() -> list[tuple[str, np.ndarray]]:
    """The designer's usual shapes as the console previews them: (what, path (N, 3) m)."""
    centres = [CENTRE, np.array([0.6, 0.0, 0.5])]                  # the form's default centre
    centres += [CENTRE + d for d in ((0.0, 0.0, 0.1), (0.0, 0.0, -0.1), (0.1, 0.0, 0.0),
                                     (0.0, 0.1, 0.0), (0.0, -0.15, 0.05), (0.0, 0.0, 0.2))]
    planes = [{"plane": "horizontal"}, {"plane": "vertical"}, {"plane": "tilted", "tilt_deg": 30},
              {"plane": "tilted", "tilt_deg": 60}]
    forms: list[dict] = []
    for r, p in itertools.product((0.03, 0.05, 0.07, 0.10, 0.15), planes):
        forms.append({"shape": "circle", "radius": r, **p})
    for size, p in itertools.product((0.10, 0.20, 0.30), planes):
        forms.append({"shape": "figure_eight", "size": size, **p})
    for length, d in itertools.product((0.10, 0.20, 0.40), ((1, 0, 0), (0, 1, 0), (0, 0, 1))):
        forms.append({"shape": "line", "length": length, "direction": list(d)})
    out = []
    for form, centre in itertools.product(forms, centres):
        spec = parse_exercise({"name": "x", "period": 8.0, "centre": centre.tolist(), **form})
        points = task_path(spec).points(np.linspace(0.0, 8.0, 120, endpoint=False), 8.0)
        out.append((f"{form} at {np.round(centre, 3).tolist()}", np.asarray(points)))
    return out


SHAPES = _shapes()


def test_a_preview_label_is_clear_of_the_centre_label_for_every_usual_shape() -> None:
    old_overlaps = 0
    for what, points in SHAPES:
        at = label_position(points, [CENTRE_LABEL])
        apart = abs(at[2] - CENTRE_LABEL[2])
        assert apart >= LABEL_GAP_M - 1e-9, (what, at)
        assert apart > LABEL_BOX_M, (what, at)             # the boxes do not meet in height
        assert np.linalg.norm(at - CENTRE_LABEL) >= LABEL_GAP_M - 1e-9
        # above the whole path, clear of its lines; at one of its points sideways
        assert at[2] >= points[:, 2].max() + LABEL_LIFT_M - 1e-9, what
        assert np.min(np.linalg.norm(points[:, :2] - at[:2], axis=1)) < 1e-12, what
        # the old place: 3 cm above the first point
        old_overlaps += abs(points[0, 2] + 0.03 - CENTRE_LABEL[2]) < LABEL_BOX_M
    assert old_overlaps >= 20, "the usual shapes should include those the old place overlapped"


def test_a_vertical_circle_no_longer_puts_its_label_on_the_centre_label() -> None:
    """A 7 cm circle in the vertical plane around the centre posture (the form's default centre):
    its first point is its top, 6 cm under the centre label, so the old rule (3 cm above the
    first point) put the preview's label 3 cm under the centre's, on it."""
    assert CENTRE.tolist() == pytest.approx([0.6, 0.0, 0.5])      # the form's default centre
    spec = parse_exercise({"name": "x", "shape": "circle", "radius": 0.07, "plane": "vertical",
                           "period": 8.0, "centre": CENTRE.tolist()})
    points = task_path(spec).points(np.linspace(0.0, 8.0, 200, endpoint=False), 8.0)
    assert CENTRE_LABEL[2] - (points[0, 2] + 0.03) == pytest.approx(0.03)
    at = label_position(points, [CENTRE_LABEL])
    assert at[2] == pytest.approx(CENTRE_LABEL[2] + LABEL_GAP_M)
    # a low path keeps its label under the centre's, a gap below it or more
    low = points - (0.0, 0.0, 0.25)
    under = label_position(low, [CENTRE_LABEL])
    assert under[2] == pytest.approx(low[:, 2].max() + LABEL_LIFT_M)
    assert CENTRE_LABEL[2] - under[2] >= LABEL_GAP_M


def test_the_label_goes_to_the_paths_point_farthest_from_the_other_labels() -> None:
    line = np.array([[0.5, -0.2, 0.3], [0.5, 0.0, 0.3], [0.5, 0.2, 0.3]])
    at = label_position(line, [np.array([0.5, 0.15, 0.9])])
    assert at.tolist() == pytest.approx([0.5, -0.2, 0.3 + LABEL_LIFT_M])
    alone = label_position(line)                           # no other label: the first point
    assert alone.tolist() == pytest.approx([0.5, -0.2, 0.3 + LABEL_LIFT_M])


def test_stacked_labels_are_all_kept_clear_of() -> None:
    """Labels one above the other: the preview's goes above those it would touch, each a gap or
    more away, whatever order they are given in."""
    path = np.array([[0.6, 0.0, 0.5], [0.6, 0.05, 0.52]])
    others = [np.array([0.6, 0.0, 0.56]), np.array([0.6, 0.3, 0.61]), np.array([0.5, 0.0, 0.69]),
              np.array([0.6, 0.0, 1.2])]
    for order in itertools.permutations(others):
        at = label_position(path, list(order))
        assert all(abs(at[2] - o[2]) >= LABEL_GAP_M - 1e-9 for o in others), at
        assert at[2] == pytest.approx(0.69 + LABEL_GAP_M)
    with pytest.raises(ValueError):
        label_position(np.zeros((0, 3)), others)


def test_a_shown_preview_puts_its_label_where_the_rule_says() -> None:
    """`PreviewPath` in a real viser scene: the label is placed by `label_position` against the
    labels it was given (the console gives the scene's, `RobotScene.label_positions`)."""
    import viser

    from web.scene import PreviewPath

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        preview = PreviewPath(server.scene, others=[CENTRE_LABEL])
        _, points = SHAPES[0]
        preview.show(points, label="preview: circle_3cm")
        assert preview.label_at is not None
        assert preview.label_at.tolist() == label_position(points, [CENTRE_LABEL]).tolist()
        preview.hide()
        assert preview.label_at is None and preview.points is None
    finally:
        server.stop()
