"""The CALVIN-protocol benchmark end to end: sequences -> layouts -> batched rollout -> results.

    out = evaluate(policy, params, env, n=1000, variant="D")
    out["metrics"]["avg_len"]

Every sequence is one world of one batch (`num_worlds = n`; worlds may be padded up to a
multiple with `pad_to`, padding worlds start finished and are dropped from the metrics).
Worlds are reset once, from each sequence's symbolic initial state (gr2jax/eval/layout.py),
with the robot at the ready pose; render domain randomisation, if the env has any, is drawn
from `seed`.

With `mesh` (a 1-D mesh, `gr2jax.parallel.make_mesh(n)`), the worlds are split across its
devices: the rollout's per-world arrays have their world axis sharded over the mesh and jit
partitions the rollout (policy parameters and the instruction table are replicated; see
`stream.run_rollout`). The worlds are padded to a multiple of the mesh size. Worlds never
interact, so the results equal a one-device run's.

With `worlds` below the number of sequences, the sequences are streamed through that many
worlds instead (gr2jax/eval/stream.py): a world whose sequence is over is reset for the next
one between chunks, each sequence from its own reset key, so no world idles while sequences
wait (one device).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from gr2jax.config import ConfigError
from gr2jax.eval import layout, metrics, rollout, stream
from gr2jax.eval.sequences import evaluation_sequences
from gr2jax.sim.instructions import EVAL_INSTRUCTION
from gr2jax.sim.task_catalog import TASK_INDEX, TASK_NAMES


def instruction_table(embed: bool, instructions=None) -> np.ndarray:
    """[34, 384] MiniLM embeddings of the held-out eval instruction of each task (row = task
    id; `instructions`: task -> text, default CALVIN's, an evaluation setting's where it names
    other objects); `embed=False` gives a [34, 1] zero table for policies that ignore language."""
    if not embed:
        return np.zeros((len(TASK_NAMES), 1), np.float32)
    from gr2jax.text.table import instruction_embeddings

    texts = EVAL_INSTRUCTION if instructions is None else instructions
    return instruction_embeddings([texts[t] for t in TASK_NAMES])


def env_instructions(env) -> dict[str, str]:
    """Task -> evaluation instruction in the env's setting (CALVIN's unless it names objects)."""
    from gr2jax.sim import settings

    setting = getattr(env, "setting", None)
    return dict(EVAL_INSTRUCTION) if setting is None else settings.eval_instructions(setting)


def _default_table(policy, embed: bool | None, env) -> np.ndarray:
    """`evaluate`'s table where none is given: the env setting's instructions, embedded where
    the policy reads images (or as `embed` says)."""
    return instruction_table(policy.needs_images if embed is None else embed, env_instructions(env))


def task_id_array(sequences) -> np.ndarray:
    """[N, 5] int32 task ids of (state, tasks) pairs or of task tuples."""
    return np.array(
        [[TASK_INDEX[t] for t in (s[1] if isinstance(s[0], dict) else s)] for s in sequences],
        np.int32,
    )


def evaluate(
    policy: rollout.Policy,
    params,
    env,
    *,
    n: int = 8,
    variant: str = "D",
    sequences=None,
    rule: rollout.ExecRule | None = None,
    max_steps: int = rollout.MAX_STEPS,
    chunk_steps: int = 60,
    record=(),
    seed: int = 0,
    progress: bool = True,
    pad_to: int = 1,
    embed: bool | None = None,
    max_total_steps: int | None = None,
    table: np.ndarray | None = None,
    mesh: Mesh | None = None,
    programs: dict | None = None,
    worlds: int = 0,
) -> dict:
    """Run the benchmark; returns {"metrics", "timing", "sequences", "result"}.

    `sequences`: (state, tasks) pairs (default: CALVIN's own list for n, `get_sequences(n)`;
    for n < 1000 not a prefix of the 1000, nor a random sample of them).
    `table`: [34, D] instruction embeddings per task id (default: `instruction_table`).
    `mesh`: split the worlds across its devices (module docstring); None: the default device.
    `programs`: compiled programs kept across calls of one evaluation in parts (see
    `stream.run_rollout`). `worlds`: stream the sequences through this many worlds (module
    docstring; 0 or >= the number of sequences: one world each).
    """
    seqs = evaluation_sequences(n) if sequences is None else list(sequences)
    if not seqs:
        raise ValueError("evaluate: no sequences (n must be >= 1)")
    states = [s for s, _ in seqs]
    num = len(seqs)
    key = jax.random.PRNGKey(seed)
    if 0 < worlds < num:
        table = _default_table(policy, embed, env) if table is None else table
        result = _streamed(
            policy,
            params,
            env,
            seqs,
            variant,
            key,
            table,
            worlds,
            mesh=mesh,
            rule=rule,
            max_steps=max_steps,
            chunk_steps=chunk_steps,
            record=record,
            progress=progress,
            max_total_steps=max_total_steps,
            programs=programs,
        )
        return _summary(seqs, result.scores, result.subtask_steps, result)
    if mesh is not None:
        pad_to = math.lcm(pad_to, mesh.size)
    width = -(-num // pad_to) * pad_to
    padded_states = states + [states[-1]] * (width - num)
    specs = layout.layout_specs(padded_states, variant)
    tasks = task_id_array([t for _, t in seqs])
    tasks = np.concatenate([tasks, np.repeat(tasks[-1:], width - num, 0)], 0)
    done = np.arange(width) >= num
    reset_keys = jax.random.split(jax.random.fold_in(key, 1), width)
    env_state = env.reset_batch(reset_keys, jax.tree_util.tree_map(jnp.asarray, specs))
    table = _default_table(policy, embed, env) if table is None else table
    result = stream.run_rollout(
        rollout.mjx_world(env),
        policy,
        params,
        env_state,
        tasks,
        table,
        rule=rule,
        max_steps=max_steps,
        chunk_steps=chunk_steps,
        key=jax.random.fold_in(key, 2),
        record=record,
        done=done,
        progress=progress,
        max_total_steps=max_total_steps,
        mesh=mesh,
        programs=programs,
    )
    return _summary(seqs, result.scores[:num], result.subtask_steps[:num], result)


def _streamed(policy, params, env, seqs, variant, key, table, worlds, *, mesh, **rollout_kw):
    """The rollout of `seqs` streamed through `worlds` worlds (stream.stream_rollouts), every
    sequence reset from its own key (the one a one-batch evaluation gives its world)."""
    if mesh is not None:
        raise ConfigError(
            "worlds= below the number of sequences streams them on one device; "
            "drop the mesh (or worlds=)"
        )
    specs = layout.layout_specs([s for s, _ in seqs], variant)
    tasks = task_id_array([t for _, t in seqs])
    keys = jax.random.split(jax.random.fold_in(key, 1), len(seqs))
    reset = jax.jit(env.reset_batch)

    def fresh(index):
        idx = np.maximum(np.asarray(index), 0)
        picked = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[idx]), specs)
        return reset(keys[idx], picked), tasks[idx]

    return stream.stream_rollouts(
        rollout.mjx_world(env),
        policy,
        params,
        fresh,
        table,
        total=len(seqs),
        worlds=worlds,
        key=jax.random.fold_in(key, 2),
        **rollout_kw,
    )


def _summary(seqs, scores, steps, result) -> dict:
    task_lists = [t for _, t in seqs]
    per_seq = [
        {
            "index": i,
            "initial_state": s,
            "tasks": list(t),
            "score": int(scores[i]),
            "subtask_steps": steps[i].tolist(),
        }
        for i, (s, t) in enumerate(seqs)
    ]
    return {
        "metrics": metrics.summarize(scores, task_lists, steps),
        "timing": result.timing(),
        "sequences": per_seq,
        "result": result,
    }
