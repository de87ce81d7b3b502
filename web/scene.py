"""The console's 3D scene: the robot from its URDF, the end-effector trace, desired paths, markers.

Everything is drawn on the viser server (not per client), so every open tab sees the same robot,
except an exercise's preview (`PreviewPath`), drawn in the scene of the tab that designs it.
Positions are in the robot base frame, in m; joint positions in rad.

Labels ("centre posture", "preview: ...") never print on top of each other: they are text of a
fixed height in the scene (`LABEL_HEIGHT_M`, so they grow and shrink with the scene as the view
zooms), and a preview's label is placed by `label_position`, at least `LABEL_GAP_M` in height
from every other label (`RobotScene.label_positions`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import viser

from web.robot_view import UrdfRobotView

#: RGB colours (0-255). The trace fades from TRACE_RGB (now) to TRACE_OLD_RGB (one cycle ago).
TRACE_RGB = np.array([31, 119, 180], dtype=np.float64)  # blue: where the hand went
TRACE_OLD_RGB = np.array([205, 222, 240], dtype=np.float64)  # pale blue, still seen on white
CURRENT_PATH_RGB = (44, 160, 44)  # green: the desired path of the motion now commanded
PREVIOUS_PATH_RGB = (255, 127, 14)  # orange: the motion before the last switch
PREVIEW_RGB = (148, 103, 189)  # purple, dashed: an exercise designed, not played
CENTRE_RGB = (214, 39, 40)  # red: the centre posture
ROBOT_RGB = (0.86, 0.86, 0.88)  # light grey links (0-1)

#: Line widths in screen pixels: the desired paths are wider than the trace, so where the hand
#: runs on a path (converged) the trace shows as a line inside it and the path as its border.
TRACE_THICKNESS_PX = 3.5
PATH_THICKNESS_PX = 6.0

#: A preview is dashed: this many segments drawn, then this many left out, along the path.
PREVIEW_DASH_ON, PREVIEW_DASH_OFF = 4, 3

#: Labels: their text is this tall in the scene (m; about 12 px at the console's starting view,
#: as viser's screen-sized labels), their box with its margin under 1.5 times that.
LABEL_HEIGHT_M = 0.025
#: Two labels' anchors are at least this far apart in height (m): more than a label's box, so
#: one prints above the other however far apart sideways they are, in every view from the side.
LABEL_GAP_M = 0.06
#: A preview's label sits this high above its path's top point (m), clear of the path's lines.
LABEL_LIFT_M = 0.03
#: The centre posture's label: this high above the centre posture's hand (m).
CENTRE_LABEL_LIFT_M = 0.13

#: How long the trace lasts when there is no cycle to measure it by (a constant posture), s.
POSTURE_TRACE_S = 5.0
#: Most points kept in the trace; beyond that older points are dropped (bounds the message size).
MAX_TRACE_POINTS = 900

#: A desired path on screen: its line segments' handle and the points (N, 3) m it was drawn from.
ShownPath = tuple[viser.LineSegmentsHandle, np.ndarray]


def closed_path_segments(points: np.ndarray) -> np.ndarray:
    """Turn a closed path of shape (N, 3) into line segments of shape (N, 2, 3), m.

    The last point joins the first. Returns an empty (0, 2, 3) array for fewer than 2 points.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"path points must have shape (N, 3); got {points.shape}")
    if points.shape[0] < 2:
        return np.zeros((0, 2, 3))
    return np.stack([points, np.roll(points, -1, axis=0)], axis=1)


def open_path_segments(points: np.ndarray) -> np.ndarray:
    """Turn a polyline of shape (N, 3) into N-1 segments of shape (N-1, 2, 3), m."""
    points = np.asarray(points, dtype=np.float64)
    if points.shape[0] < 2:
        return np.zeros((0, 2, 3))
    return np.stack([points[:-1], points[1:]], axis=1)


def dashed_segments(points: np.ndarray, on: int = PREVIEW_DASH_ON,
                    off: int = PREVIEW_DASH_OFF) -> np.ndarray:
    """The closed path (N, 3) m as dashes: of its N segments, `on` kept then `off` left out,
    repeated; shape (M, 2, 3). Fewer than on + off segments: all of them (too short to dash)."""
    segments = closed_path_segments(points)
    if on < 1 or off < 0:
        raise ValueError(f"dash of {on} on, {off} off: need on >= 1, off >= 0")
    if segments.shape[0] < on + off:
        return segments
    keep = (np.arange(segments.shape[0]) % (on + off)) < on
    return segments[keep]


def label_position(points: np.ndarray, others: Sequence[np.ndarray] | np.ndarray = (), *,
                   lift: float = LABEL_LIFT_M, gap: float = LABEL_GAP_M) -> np.ndarray:
    """Where the label of the path `points` (N, 3) m goes, clear of the labels at `others`
    (K, 3) m: returns its anchor (3,) m.

    The rule: sideways (x, y), at the path's point farthest in the horizontal plane from the
    other labels (its first point when there are none); in height, `lift` above the path's top
    point, then, where an other label is closer than `gap` in height, raised to `gap` above it
    (going through them lowest first, so it ends `gap` or more from each). Height is what keeps
    labels apart: they are much wider than tall, and the console's camera has +z up.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    others = np.asarray(others, dtype=np.float64).reshape(-1, 3)
    if points.shape[0] == 0:
        raise ValueError("a path's label needs at least one point")
    k = 0
    if others.shape[0]:
        sideways = np.linalg.norm(points[:, None, :2] - others[None, :, :2], axis=2).min(axis=1)
        k = int(np.argmax(sideways))
    z = float(points[:, 2].max()) + lift
    for other_z in np.sort(others[:, 2]):
        if abs(z - other_z) < gap:
            z = float(other_z) + gap
    return np.array([points[k, 0], points[k, 1], z])


def add_scene_label(scene: viser.SceneApi, name: str, text: str,
                    position: np.ndarray | tuple[float, float, float]) -> viser.LabelHandle:
    """A label of LABEL_HEIGHT_M text in the scene at `position` (3,) m (in `name`'s parent)."""
    return scene.add_label(name, text, position=tuple(float(v) for v in position),
                           font_size_mode="scene", font_scene_height=LABEL_HEIGHT_M)


class PreviewPath:
    """A designed exercise's path, dashed purple, in one tab's scene (`client.scene`), with a
    "preview" label above it (`label_position`: clear of the labels at `others`, (K, 3) m, e.g.
    the centre posture's): what the arm would follow, before it is played."""

    def __init__(self, scene: viser.SceneApi, name: str = "/therapy/preview",
                 others: Sequence[np.ndarray] = ()) -> None:
        self._scene = scene
        self._name = name
        self._others = tuple(np.asarray(p, dtype=np.float64).reshape(3) for p in others)
        self._handles: list[viser.SceneNodeHandle] = []
        self.points: np.ndarray | None = None
        #: where the label shown is (3,) m, None when none is
        self.label_at: np.ndarray | None = None

    def show(self, points: np.ndarray, label: str = "preview") -> None:
        """Draw the closed path `points` (N, 3) m, replacing the one shown."""
        points = np.asarray(points, dtype=np.float64)
        segments = dashed_segments(points)
        self.hide()
        if segments.shape[0] == 0:
            return
        self._handles.append(self._scene.add_line_segments(
            self._name, segments, PREVIEW_RGB, thickness=PATH_THICKNESS_PX,
            thickness_units="screen"))
        self.label_at = label_position(points, self._others)
        self._handles.append(add_scene_label(self._scene, f"{self._name}_label", label,
                                             self.label_at))
        self.points = points

    def hide(self) -> None:
        """Remove the preview (nothing when none is shown)."""
        for handle in self._handles:
            try:
                handle.remove()
            except Exception:  # noqa: BLE001 - the tab may be gone already
                pass
        self._handles.clear()
        self.points = None
        self.label_at = None


def fading_colors(ages: np.ndarray, window: float) -> np.ndarray:
    """Per-segment colours, shape (N, 2, 3) uint8, for segments whose end points have `ages` (N, 2) s.

    Age 0 gets TRACE_RGB; age >= window gets TRACE_OLD_RGB (linear blend in between).
    """
    fade = np.clip(np.asarray(ages, dtype=np.float64) / max(window, 1e-9), 0.0, 1.0)[..., None]
    rgb = TRACE_RGB * (1.0 - fade) + TRACE_OLD_RGB * fade
    return np.round(rgb).astype(np.uint8)


class EndEffectorTrace:
    """The end-effector positions of the last cycle, as a fading line.

    Points are appended with their time (s); `window(period)` is the trace length: one period,
    or POSTURE_TRACE_S for a posture (period None).
    """

    def __init__(self, server: viser.ViserServer, name: str = "/trace") -> None:
        self._server = server
        self._name = name
        self._times: deque[float] = deque(maxlen=MAX_TRACE_POINTS)
        self._points: deque[np.ndarray] = deque(maxlen=MAX_TRACE_POINTS)
        self._handle: viser.LineSegmentsHandle | None = None

    @staticmethod
    def window(period: float | None) -> float:
        """Length of the trace in s for a motion played at `period` (None: a posture)."""
        return float(period) if period else POSTURE_TRACE_S

    def append(self, t: float, ee: np.ndarray) -> None:
        """Add the end-effector position `ee` (3,) m at loop time `t` s; a time going back clears."""
        if self._times and t < self._times[-1]:
            self.clear()
        self._times.append(float(t))
        self._points.append(np.asarray(ee, dtype=np.float64).reshape(3))

    def clear(self) -> None:
        """Forget every point."""
        self._times.clear()
        self._points.clear()

    def segments(self, period: float | None) -> tuple[np.ndarray, np.ndarray]:
        """The trace as (segments (N, 2, 3) m, colours (N, 2, 3) uint8), oldest first.

        Drops points older than one window before the newest point.
        """
        window = self.window(period)
        if self._times:
            newest = self._times[-1]
            while self._times and self._times[0] < newest - window:
                self._times.popleft()
                self._points.popleft()
        if len(self._points) < 2:
            return np.zeros((0, 2, 3)), np.zeros((0, 2, 3), dtype=np.uint8)
        times = np.fromiter(self._times, dtype=np.float64)
        points = np.stack(list(self._points))
        ages = times[-1] - np.stack([times[:-1], times[1:]], axis=1)
        return open_path_segments(points), fading_colors(ages, window)

    def draw(self, period: float | None) -> None:
        """Send the trace to the page (replaces the previous one)."""
        segments, colors = self.segments(period)
        if segments.shape[0] == 0:
            if self._handle is not None:
                self._handle.visible = False
            return
        if self._handle is None:
            self._handle = self._server.scene.add_line_segments(
                self._name, segments, colors, thickness=TRACE_THICKNESS_PX,
                thickness_units="screen")
        else:
            # Arrays of a new length: viser sends the new props in one update.
            self._handle.points = segments.astype(np.float32)
            self._handle.colors = colors
            self._handle.visible = True


class RobotScene:
    """The iiwa (or any URDF robot), a floor grid, desired paths, the centre marker and the trace.

    Args:
        server: the viser server to draw on.
        urdf_path: the robot's URDF file (meshes resolved relative to it).
        joint_names: the controller's joint order, length n; the URDF may list them in another
            order and may have more joints (held at 0).
        centre: the centre posture's end-effector position (3,) m, or None for no marker.

    Attributes:
        label_positions: where the scene's own labels are, (3,) m each (the centre posture's
            when there is a marker): a preview's label keeps clear of them (`PreviewPath`).
    """

    def __init__(self, server: viser.ViserServer, urdf_path: str | Path, joint_names: Sequence[str],
                 centre: np.ndarray | None) -> None:
        self._server = server
        server.scene.set_up_direction("+z")
        # No shadows: without a GPU (software WebGL) they cost most of the frame time.
        server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        # No environment map either (it is the other large cost); a sky/ground light instead.
        server.scene.configure_environment_map(None)
        server.scene.add_light_hemisphere("/light/sky", sky_color=(255, 255, 255),
                                          ground_color=(120, 120, 130), intensity=1.6)
        server.scene.add_grid("/floor", width=2.0, height=2.0, cell_size=0.1, section_size=0.5,
                              plane="xy", position=(0.0, 0.0, 0.0), shadow_opacity=0.0)
        # One light grey for every link: the URDF's own materials render almost black without
        # the environment map, which is off for speed (see above).
        self.robot = UrdfRobotView(server, urdf_path, root="/robot", color=ROBOT_RGB)
        urdf_order = list(self.robot.joint_names)
        unknown = [name for name in joint_names if name not in urdf_order]
        if unknown:
            raise ValueError(f"URDF {urdf_path} has no actuated joint(s) {unknown}; it has {urdf_order}")
        # The URDF's joints the controller does not drive (e.g. gripper fingers) stay at 0, as in
        # the robot's kinematic model; urdf_q[self._urdf_index] = q fills in the driven ones.
        self._urdf_q = np.zeros(len(urdf_order))
        self._urdf_index = np.array([urdf_order.index(name) for name in joint_names], dtype=int)
        self.trace = EndEffectorTrace(server)
        self._current_path: ShownPath | None = None
        self._previous_path: ShownPath | None = None
        self.label_positions: tuple[np.ndarray, ...] = ()
        if centre is not None:
            centre = np.asarray(centre, dtype=np.float64).reshape(3)
            server.scene.add_icosphere("/centre", radius=0.02, color=CENTRE_RGB, cast_shadow=False,
                                       receive_shadow=False, position=tuple(centre))
            lift = (0.0, 0.0, CENTRE_LABEL_LIFT_M)
            add_scene_label(server.scene, "/centre/label", "centre posture", lift)
            self.label_positions = (centre + lift,)

    def set_joints(self, q: np.ndarray) -> None:
        """Move the robot to joint positions `q` (n,) rad, in the controller's joint order."""
        self._urdf_q[self._urdf_index] = np.asarray(q, dtype=np.float64)
        self.robot.set_joints(self._urdf_q)

    def set_desired_paths(self, current: np.ndarray | None, previous: np.ndarray | None) -> None:
        """Show the current desired end-effector path (N, 3) m and, during a transition, the previous.

        None hides a path. Paths are drawn closed (a cycle); a path identical to the one shown is
        not sent again.
        """
        self._current_path = self._draw_path("/desired/current", self._current_path, current,
                                             CURRENT_PATH_RGB)
        self._previous_path = self._draw_path("/desired/previous", self._previous_path, previous,
                                              PREVIOUS_PATH_RGB)

    def _draw_path(self, name: str, shown: ShownPath | None, points: np.ndarray | None,
                   rgb: tuple[int, int, int]) -> ShownPath | None:
        """(handle, points) now on screen under `name`, after replacing `shown` by `points`."""
        if shown is not None and points is not None and shown[1] is points:
            return shown
        if shown is not None:
            shown[0].remove()
        segments = None if points is None else closed_path_segments(points)
        if segments is None or segments.shape[0] == 0:
            return None
        handle = self._server.scene.add_line_segments(name, segments, rgb,
                                                      thickness=PATH_THICKNESS_PX,
                                                      thickness_units="screen")
        return handle, points
