"""How one call's batch rows are sampled.

A row is ``(seed, set, sample)`` and draws from its own generator (:func:`row_generators`), so a
sample does not depend on how many are drawn beside it or on how the rows are split. The rows go
to the sampler in runs: chunks that fit the call's memory budget, or with ``batch_invariant``
blocks of exactly :data:`ROW_BLOCK` rows with the same number of keyframe tokens (the last
block of each count padded), side by side on the free cores under the policy of
:mod:`ninb.threads`. Every operator of the sampler works row by row at a given shape, so a
row's bits depend on its block's shape only, not on which other rows share the block: sets
with as many keys are packed together, and 32 one-sample sets take 8 blocks, not 32. Requests longer than the model's window are
chained (:mod:`ninb.chaining`) through the same runs.
"""

from __future__ import annotations

import dataclasses
from contextlib import nullcontext
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from . import threads as _threads
from ._checks import MAX_ROWS
from .chaining import WindowJob, chain
from .guidance.keys import key_token_counts

__all__ = ["MAX_ROWS", "ROW_BLOCK", "DEFAULT_MEMORY_BUDGET", "Row", "row_generators", "generator_device",
           "chunk_rows", "plan_runs", "sample_rows", "sample_chained"]

#: with ``batch_invariant=True`` every sampler run holds exactly this many rows with the same
#: number of keyframe tokens (the last block padded): CPU matrix kernels round differently for
#: other batch sizes, and the token axis is the largest count of the run.
#: Four rows: a 4-sample call (the demo's) is one block on one core, which a competing process
#: cannot slow beyond its core; two 2-row blocks side by side were no faster idle and 1.3-1.7x
#: slower beside a busy process, and cost 1.8x the CPU (BENCHMARKS.md, "Contention").
ROW_BLOCK = 4
#: default working-memory budget of one call (bytes); rows are sampled in chunks that fit it.
DEFAULT_MEMORY_BUDGET = 1 << 30
# working memory per batch row on a 128-frame window, measured on bandai-small (peak RSS
# over the base at 256 rows): 1.3-1.9 MB for the DDIM methods, ~0.9 MB more per DNO ODE step
_ROW_BYTES = 2 << 20
_DNO_ROW_BYTES_PER_ODE_STEP = 1 << 20

Row = Tuple[int, int, int]
#: ``sample_chunk(key_rot, key_root, key_mask, generators, opts) -> (rotations, root positions)``
ChunkSampler = Callable[..., Tuple[torch.Tensor, torch.Tensor]]


def row_generators(seed: int, set_index: int, samples: Sequence[int],
                   device: Union[str, torch.device, None] = None) -> List[torch.Generator]:
    """One generator per batch row, seeded from ``(seed, set_index, sample)``.

    Sample ``k`` of a set therefore draws the same noise whatever ``n_samples`` is, and
    however the rows are chunked. The streams come from numpy's ``SeedSequence``, which
    mixes the three numbers into independent 64-bit seeds. ``device`` (default CPU) is where
    the generators draw: a CUDA generator's stream differs from a CPU one's for the same seed.
    """
    out = []
    for k in samples:
        state = np.random.SeedSequence(int(seed), spawn_key=(int(set_index), int(k))).generate_state(2, np.uint32)
        out.append(torch.Generator(device=device or "cpu").manual_seed(int(state[0]) << 32 | int(state[1])))
    return out


def generator_device(device: torch.device) -> torch.device:
    """Where a pipeline on ``device`` draws its noise: the GPU itself for CUDA (no host copy per
    step), else the CPU."""
    return device if device.type == "cuda" else torch.device("cpu")


def chunk_rows(memory_budget: int, method: str, dno_ode_steps: int) -> int:
    """Rows of one sampler run that fit ``memory_budget`` bytes."""
    per_row = _ROW_BYTES + (_DNO_ROW_BYTES_PER_ODE_STEP * dno_ode_steps if method == "dno" else 0)
    return max(1, memory_budget // per_row)


def plan_runs(rows: Sequence[Row], batch_invariant: bool, chunk: int,
              token_counts: Optional[Sequence[int]] = None) -> List[List[int]]:
    """Row indices of each sampler run: chunks of ``chunk`` rows, or with ``batch_invariant``
    blocks of :data:`ROW_BLOCK` rows whose ``token_counts`` (keyframe tokens per row; ``None``:
    all alike) are equal, in row order within each count."""
    if not batch_invariant:
        return [list(range(lo, min(len(rows), lo + chunk))) for lo in range(0, len(rows), chunk)]
    counts = [0] * len(rows) if token_counts is None else [int(c) for c in token_counts]
    groups: dict = {}
    for i, c in enumerate(counts):
        groups.setdefault(c, []).append(i)
    return [idx[lo:lo + ROW_BLOCK] for idx in groups.values() for lo in range(0, len(idx), ROW_BLOCK)]


def sample_rows(sample_chunk: ChunkSampler, key_rot: torch.Tensor, key_root: torch.Tensor, key_mask: torch.Tensor,
                rows: Sequence[Row], opts, chunk: int) -> Tuple[torch.Tensor, torch.Tensor]:
    """Rows ``(seed, set, sample)`` of canonical keys, one ``sample_chunk`` call per run
    (:func:`plan_runs`), each row its own generator. ``opts`` holds the call's ``batch_invariant``,
    ``threads`` and ``progress``."""
    qs, rs = [], []
    # Guidance differentiates through the decoder, which inference_mode forbids: leave it
    # (a caller's inference_mode block is a common pattern in serving code) and work on
    # ordinary copies of tensors created inside it.
    with torch.inference_mode(False):
        key_rot, key_root, key_mask = (x.clone() if x.is_inference() else x for x in (key_rot, key_root, key_mask))
        n_joints = key_rot.shape[-2]
        runs = plan_runs(rows, opts.batch_invariant, chunk, key_token_counts(key_mask, n_joints).tolist())
        workers = _threads.parallel_workers(len(runs), opts.threads) if opts.batch_invariant else 1

        def job(n: int, idx: List[int]):
            gens = [row_generators(*rows[j][:2], [rows[j][2]])[0] for j in idx]
            sel = list(idx)
            if opts.batch_invariant and len(idx) < ROW_BLOCK:
                # pad with copies of the last row, drawing from streams no real sample uses
                pad = ROW_BLOCK - len(idx)
                sel += [idx[-1]] * pad
                seed, set_index, _ = rows[idx[-1]]
                gens += row_generators(seed, set_index, range(1 << 32, (1 << 32) + pad))
            contiguous = sel == list(range(sel[0], sel[-1] + 1))
            ix = slice(sel[0], sel[-1] + 1) if contiguous else torch.tensor(sel)  # a slice copies nothing
            # blocks side by side: one progress bar per wave of workers, not one per block
            o = opts if n % workers == 0 or not opts.progress else dataclasses.replace(opts, progress=False)
            with torch.inference_mode(False), _threads.sampling_threads(len(sel), opts.threads):
                q, r = sample_chunk(key_rot[ix], key_root[ix], key_mask[ix], gens, o)
            return q[: len(idx)], r[: len(idx)]

        jobs = [lambda n=n, idx=idx: job(n, idx) for n, idx in enumerate(runs)]
        # torch's MKL thread count is process-wide: hold one thread for the whole parallel section
        outer = _threads.sampling_threads(ROW_BLOCK, opts.threads) if workers > 1 else nullcontext()
        with outer:
            for q, r in _threads.run_parallel(jobs, workers):
                qs.append(q)
                rs.append(r)
        q, r = torch.cat(qs), torch.cat(rs)
        order = [i for idx in runs for i in idx]
        if order != list(range(len(rows))):  # runs grouped rows by token count: back to row order
            back = torch.empty(len(order), dtype=torch.long)
            back[torch.tensor(order)] = torch.arange(len(order))
            q, r = q[back.to(q.device)], r[back.to(r.device)]
    return q, r


def sample_chained(sample_keys: Callable, on_grid: Sequence, model_len: int, window: int, n_samples: int,
                   rows: Sequence[Row], opts) -> Tuple[torch.Tensor, torch.Tensor]:
    """Rows longer than the window, by :func:`ninb.chaining.chain`: window ``w`` of row
    ``(seed, set, sample)`` draws from the generator of ``(seed, set + w * 2**32, sample)``.
    ``sample_keys(keysets, rows, opts)`` samples one window per keyframe set (on the model's
    grid) and returns its world-space ``(local_rot, root_pos)`` arrays. With ``batch_invariant``
    each row's windows of a pass are one sampler run of their own, whose batch depends on that
    row's keys alone (so the bits do not depend on the call)."""
    run_opts = dataclasses.replace(opts, batch_invariant=False)

    def sample(jobs: Sequence[WindowJob]) -> List[Tuple[np.ndarray, np.ndarray]]:
        window_rows = [(rows[j.row][0], rows[j.row][1] + (j.window << 32), rows[j.row][2]) for j in jobs]
        return sample_keys([j.keys for j in jobs], window_rows, run_opts)

    if not opts.batch_invariant:
        q, r = chain([on_grid[i // n_samples] for i in range(len(rows))], model_len, window, sample)
        return torch.from_numpy(q), torch.from_numpy(r)

    # batch-invariant: each row is chained on its own (its batches depend on its keys alone),
    # the rows side by side on the free cores like the blocks of a short request
    def one_row(i: int) -> Tuple[np.ndarray, np.ndarray]:
        def sample_row(jobs: Sequence[WindowJob]) -> List[Tuple[np.ndarray, np.ndarray]]:
            return sample([dataclasses.replace(j, row=i) for j in jobs])

        return chain([on_grid[i // n_samples]], model_len, window, sample_row)

    workers = _threads.parallel_workers(len(rows), opts.threads)
    outer = _threads.sampling_threads(ROW_BLOCK, opts.threads) if workers > 1 else nullcontext()
    with outer:
        parts = _threads.run_parallel([lambda i=i: one_row(i) for i in range(len(rows))], workers)
    return (torch.from_numpy(np.concatenate([p[0] for p in parts])),
            torch.from_numpy(np.concatenate([p[1] for p in parts])))
