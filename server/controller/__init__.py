"""The controller: the one command path of the service, in the API process.

REST routes, the websocket stream and the therapist console all call `Controller` methods, so
every client gets the same validation and the same record. The controller steps nothing: the
CPG loop runs in its own process (`server.runtime`), and the controller

1. validates a request once (`server.validation`: motion names, T_min through `cpg.prepare`,
   finite numbers, bounds, program timelines; `program` compiles timelines and sets);
2. writes its history row and waits until the row is durable (`server.storage`); when the
   history cannot be written the request is refused with 503 and nothing changes (fail-closed);
3. sends a typed command (`server.runtime.commands`) to the runtime, which applies it at its
   next tick and acknowledges it (applied at loop sequence number N, or refused with the reason);
4. answers with a typed record (`server.records`) and tells the listeners.

Reads (`latest`, `state`, `program_status`, `health`, the recording) come from the runtime's
shared memory and never wait for the loop. If the runtime process dies, health turns `degraded`
at once, commands answer 503, the stream frames say `dead`, and a new runtime starts that holds
the last published posture; it never resumes a motion by itself.

Threads: callers (uvicorn's worker threads, the console) run the command path, serialised by a
lock; the supervisor's reader thread delivers the runtime's acknowledgements and events; the
event thread calls listeners (`add_listener`), so a slow listener never delays a request.

The rooms, each with one job, depending one way (later ones on earlier ones, never back):

    catalogue   the motions and the bounds in force, the limit checks
    program     timelines and programs of sets -> the runtime's entries (pure)
    bus         listeners and the event thread
    readmodel   frames, setpoint, station, state, program status, loop timing, robot, health
    recorder    history rows that are not commands (start, stop, notes, stops) and refusals
    executor    one command: the station's table, the durable row, the runtime, the answer
    handlers    each request: the lock, its validation, its runtime command, what it changed
    restart     the runtime's own events, its death and restart, crash recovery points
    facade      `Controller`: builds the rooms, the lifecycle, the public methods
"""

from server.controller.facade import Controller
from server.runtime.reader import HOLD_MOTION
from server.validation import CommandError

__all__ = ["HOLD_MOTION", "CommandError", "Controller"]
