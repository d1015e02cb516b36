"""One rollout engine for making data and for judging policies.

- `policy.py`: the `Policy` interface (pure functions over a carry batched over worlds) and the
  scripted expert behind it; the evaluation and the data generation take the same policies.
- `world.py`: the batched `World` (step / observe / task_state / success / render) of an env.
- `engine.py`: the refilling engine of the data generation: planned rollouts on a fixed batch
  of worlds, one jitted `lax.scan` of control steps per chunk, finished worlds refilled between
  chunks while the host cuts the last chunk's records.

CALVIN's scored multi-step rollout (`gr2jax/eval/rollout.py`) runs the same policies and world.
"""
