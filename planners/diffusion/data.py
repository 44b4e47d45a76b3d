"""Training data for the denoiser: datasets in, augmented batches in unit coordinates out.

``load_training_set(paths, horizon)`` reads ``pdmsim.dataset/1`` files (``pdmsim.dataset``)
into ``Item`` s; trajectories of another horizon are resampled in time to ``horizon``
(``conditioning.resample_time``). ``split`` holds out a fraction of the instances.
``Batcher`` draws batches: a bucket of similar agent counts (N in (2^(k-1), 2^k]) is chosen
with probability proportional to its number of agents (summed over its instances), then ``agents_per_batch // N`` of its
instances (at least one), each under a random D4 symmetry and agent permutation
(``augment.random_augment``), padded to the bucket's largest N and the batch's largest M.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pdmsim.dataset_file import load_dataset
from pdmsim.errors import InputError

from .augment import Sample, random_augment
from .conditioning import Conditioning, collate, conditioning_from_arrays, resample_time
from .frame import frame_of_workspace


@dataclass(frozen=True)
class Item:
    """One training instance: the sample [m] at the training horizon, its workspace and dt."""

    sample: Sample
    workspace: np.ndarray  # (2, 2) [m]
    dt: float  # [s] at the training horizon (resampling keeps the duration)
    source: int  # index of the dataset file it came from

    @property
    def n_agents(self) -> int:
        return len(self.sample.starts)


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_training_set(paths: list[str], horizon: int) -> tuple[list[Item], list[dict]]:
    """All instances of ``paths`` at ``horizon`` waypoints, and one record per file
    (path, sha256, family, instances, resampled: how many had another horizon)."""
    items: list[Item] = []
    records = []
    for i, path in enumerate(paths):
        instances = load_dataset(path)
        if not instances:
            raise InputError(f"{path}: the dataset holds no instances")
        resampled = 0
        for inst in instances:
            scn, traj = inst.scenario, inst.trajectories
            if not np.all(np.isfinite(traj)):
                raise InputError(f"{path}: instance {inst.index}: non-finite trajectory")
            dt = scn.dt
            if scn.horizon != horizon:
                resampled += 1
                dt = scn.dt * (scn.horizon - 1) / (horizon - 1)
                traj = resample_time(traj, horizon)
            items.append(Item(Sample.from_scenario(scn, traj), np.asarray(scn.workspace, float), dt, i))
        records.append({"path": str(path), "sha256": sha256(path), "family": instances[0].scenario.family,
                        "instances": len(instances), "resampled": resampled})
    return items, records


def split(items: list[Item], val_fraction: float, seed: int) -> tuple[list[Item], list[Item]]:
    """(train, held-out) by instance; at least one held out when ``val_fraction`` > 0."""
    if not 0 <= val_fraction < 1:
        raise InputError(f"--val-fraction: must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(len(items))
    n_val = int(round(val_fraction * len(items)))
    if val_fraction > 0:
        n_val = max(1, n_val)
    if n_val >= len(items):
        raise InputError(f"--val-fraction: leaves no training instance out of {len(items)}")
    val = sorted(order[:n_val])
    train = sorted(order[n_val:])
    return [items[k] for k in train], [items[k] for k in val]


def to_unit(item: Item, sample: Sample) -> tuple[torch.Tensor, Conditioning]:
    """(x0 (1, N, H, 2), cond) of ``sample`` (an augmented copy of ``item.sample``)."""
    frame = frame_of_workspace(item.workspace)
    duration = (sample.trajectories.shape[1] - 1) * item.dt
    cond = conditioning_from_arrays(frame, sample.starts, sample.goals, sample.radii, sample.vmax,
                                    item.dt, sample.obstacle_centers, sample.obstacle_radii, sample.boxes,
                                    sample.mover_radii, sample.mover_paths, duration)
    x0 = torch.as_tensor(frame.to_unit(sample.trajectories), dtype=torch.float32)[None]
    return x0, cond


def make_batch(pairs: list[tuple[torch.Tensor, Conditioning]]) -> tuple[torch.Tensor, Conditioning]:
    """Stack (x0, cond) pairs of possibly different N and M, zero-padded and masked."""
    cond = collate([c for _, c in pairs])
    n = cond.starts.shape[1]
    x0 = torch.cat([torch.cat([x, x.new_zeros(1, n - x.shape[1], *x.shape[2:])], dim=1) for x, _ in pairs])
    return x0, cond


def bucket_of(n: int) -> int:
    return int(np.ceil(np.log2(max(n, 1))))


class Batcher:
    """Random augmented batches from ``items`` (see the module docstring)."""

    def __init__(self, items: list[Item], agents_per_batch: int, rng: np.random.Generator):
        self.items = items
        self.agents_per_batch = int(agents_per_batch)
        self.rng = rng
        buckets: dict[int, list[int]] = {}
        for k, it in enumerate(items):
            buckets.setdefault(bucket_of(it.n_agents), []).append(k)
        self.buckets = [buckets[b] for b in sorted(buckets)]
        # every agent trajectory equally likely: large crowds are few instances but many agents
        agents = np.array([sum(items[k].n_agents for k in b) for b in self.buckets], float)
        self.weights = agents / agents.sum()

    def next(self) -> tuple[torch.Tensor, Conditioning]:
        bucket = self.buckets[self.rng.choice(len(self.buckets), p=self.weights)]
        n_max = max(self.items[k].n_agents for k in bucket)
        size = max(1, self.agents_per_batch // n_max)
        chosen = self.rng.choice(bucket, size=size, replace=len(bucket) < size)
        pairs = []
        for k in chosen:
            it = self.items[int(k)]
            s, _, _ = random_augment(it.sample, self.rng, it.workspace)
            pairs.append(to_unit(it, s))
        return make_batch(pairs)


def deviation_std(items: list[Item]) -> float:
    """The RMS over agents, interior waypoints and both axes of (trajectory - straight line),
    in unit coordinates: the ``sigma_data`` of the denoiser."""
    total, count = 0.0, 0
    for it in items:
        frame = frame_of_workspace(it.workspace)
        s = it.sample
        h = s.trajectories.shape[1]
        w = np.linspace(0.0, 1.0, h)[None, :, None]
        line = s.starts[:, None] * (1 - w) + s.goals[:, None] * w
        dev = frame.length_to_unit(s.trajectories - line)[:, 1:-1]
        total += float(np.sum(dev**2))
        count += dev.size
    return float(np.sqrt(total / max(count, 1)))
