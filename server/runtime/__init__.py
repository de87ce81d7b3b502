"""The runtime: the CPG loop in its own process, and the API process's side of it.

Modules: `shared` (the shared-memory block: frame ring with a seqlock, loop timing, recording),
`commands` (the typed commands, acknowledgements and events that cross the process boundary),
`process` (the runtime process: oscillator, program, simulated arm, fixed-rate loop),
`supervisor` (starts, watches and restarts the runtime from the API process), `reader`
(decodes frames, timing and the recording in the API process).
"""
