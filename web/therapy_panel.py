"""The therapy panel of one tab: the patient, the session, an exercise designed live.

Three folders per tab (per-client GUI, like `web.controls.TabControls`):

- **Patient** (`web.therapy_patients`): pick one, create one or edit the one picked;
- **Session** (`web.therapy_session`): start one for the patient picked, end it, open its report
  and the patient's progress, play a saved exercise (or play it as sets);
- **Design an exercise** (`web.therapy_design`): preview an exercise for the patient, save it.

Everything is done by the therapy service's own methods (`server.therapy.service`, the ones the
REST routes call) and the controller's, with `client="console <name> from <ip:port>"`, so the
history records a console action as it records the same call over REST (`web.therapy_tab`). What
changes the arm or the records (patients, exercises saved, sessions, play) needs the control
lock; reading and a preview do not. The records come from the console's `web.therapy_hub.TherapyHub`.
"""

from __future__ import annotations

import viser

from web import words
from web.control_lock import Tab
from web.therapy_design import DesignFolder
from web.therapy_hub import TherapyContext, TherapyHub, TherapyView
from web.therapy_patients import PatientFolder
from web.therapy_session import SessionFolder
from web.therapy_tab import TherapyTab

#: GUI order of the folders: after the tab's library controls and program (web.controls, 4 and
#: 4.5), before the shared feed (web.panels, 5).
ORDER_PATIENT, ORDER_SESSION, ORDER_DESIGN = 4.6, 4.7, 4.8


class TherapyPanel:
    """The therapy folders of one tab (see the module doc)."""

    def __init__(self, client: viser.ClientHandle, tab: Tab, ctx: TherapyContext,
                 hub: TherapyHub) -> None:
        self.tab = tab
        self._t = t = TherapyTab(client, tab, ctx, hub)
        gui = client.gui
        with gui.add_folder(words.PATIENT_FOLDER, order=ORDER_PATIENT):
            self.patients = PatientFolder(t, on_pick=self._on_pick, on_saved=self._resync_patient)
        with gui.add_folder(words.SESSION_FOLDER, order=ORDER_SESSION):
            self.session = SessionFolder(t)
        with gui.add_folder(words.DESIGN_FOLDER, order=ORDER_DESIGN, expand_by_default=False):
            self.design = DesignFolder(t, on_saved=self._on_exercise_saved,
                                       on_built=self._on_built)

    @property
    def patient_id(self) -> int | None:
        """The patient picked in this tab (None for none)."""
        return self._t.patient_id

    def _on_pick(self) -> None:
        self.design.forget()
        self._resync_patient()

    def _on_exercise_saved(self, name: str) -> None:
        self.session.select_saved = name  # picked once the hub lists it

    def _on_built(self) -> None:
        if self._t.view is not None:
            self.sync(self._t.view)

    def _resync_patient(self) -> None:
        """The patient folders again at once (a patient picked or saved in this tab)."""
        if self._t.view is not None:
            self._sync_patient(self._t.view, force=True)

    def sync(self, view: TherapyView) -> None:
        """Show the records (and the lock) in this tab's inputs; no action is taken."""
        with self._t.lock:
            self._t.view = view
            self._sync_patient(view)
            self.session.sync(view)

    def _sync_patient(self, view: TherapyView, force: bool = False) -> None:
        """What depends on the patient picked: their folder, the design's buttons, the saved
        exercises (`force`: fill in the period of the one picked)."""
        holds = self._t.ctx.lock.holds(self.tab)
        patient = self.patients.sync(view, holds)
        self.design.sync(view.started and not view.error, patient, holds)
        self.session.sync_saved(view, patient, holds, force)
        self.design.show_shape_fields()

    def close(self) -> None:
        """Forget a window still open (the tab went away)."""
        self._t.modal.modal = None
