"""The runtime: the CPG loop in its own process, and the API process's side of it.

Modules: `shared` (the shared-memory block: frame ring with a seqlock, loop timing, recording),
`commands` (the typed commands, acknowledgements and events that cross the process boundary),
`process` (the runtime process: its entry point, threads and signals; `scheduling`, what it
asks of the OS), `tick` (the `Runtime`: oscillator, simulated arm and the tick, with its parts
`apply` (commands), `program` (program steps) and `frames` (frames and recording)),
`supervisor` (starts, watches and restarts the runtime from the API process), `reader`
(decodes frames, timing and the recording in the API process).
"""
