"""The cost model behind ``ccalib plan``: CPU time per job and wall time on N CPUs.

A job's CPU time is its size (``units``: env steps to train, transitions to calibrate on,
episodes to evaluate, nominal episodes to screen a model-provided agent) times a rate in CPU
seconds per unit. The rate of a job's group (kind, env, variant: the algo of a train job, the
method of a calibrate or evaluate job) is the median over finished jobs of that group in the
store (:func:`service.store.reads.finished_jobs`); with none, the measured rate of another
variant of its kind and env times the benchmarks' ratio of the two (the median over such
variants); with none in the benchmarks, the median of its kind and env; with none,
:data:`BENCHMARK_RATES` (benchmarks/results/). A model-provided agent's "train" job trains
nothing: it is a group of its own (:data:`SCREEN`), priced per screening episode as an
uncalibrated evaluation episode of its env, never per env step of a training.
The wall time on N CPUs is the larger of total / N and the critical path, evaluation jobs
counted as split along their grid (service/planner/chunks.py). docs/scaling.md checks it.
"""

from __future__ import annotations

import functools
import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from service.planner.chunks import Chunks
from service.planner.jobs import JOB_KINDS, PlannedJob

# CPU seconds per unit on this machine, from benchmarks/results/ (one torch thread):
# train, per env step: training.md "projected s per seed" / "full run: steps";
# calibrate, per transition: the thesis CartPole jobs (10,000 transitions, two collections and
#   a fit: 4-9 s each), other envs scaled by their sim's step cost and CC-NN's index cost;
# evaluate, per episode: evaluation.md's batched cost per step (1 / steps/s) plus the
#   calibrator's offsets per state (calibration.md, batch 250), times steps per episode
#   (evaluation.md's; LunarLander: ~340, the trained agents' from the README's protocol cost);
#   CC-NN's share above "none" scaled by the compiled tree's time over cKDTree's in ccnn.md
#   (k 50, summed over its three shift values: 0.568, 0.586, 0.728, 0.533 in the order below).
BENCHMARK_RATES: dict[tuple[str, str], dict[str, float]] = {
    ("train", "CartPole-v1"): {"dqn": 90 / 50_176, "ddqn": 81 / 50_176, "cql": 75 / 50_176},
    ("train", "MountainCar-v0"): {"dqn": 214 / 120_000, "ddqn": 230 / 120_000, "cql": 259 / 120_000},
    ("train", "Acrobot-v1"): {"dqn": 378 / 100_000, "ddqn": 393 / 100_000, "cql": 305 / 100_000},
    ("train", "LunarLander-v3"): {"dqn": 91 / 100_000, "ddqn": 127 / 100_000, "cql": 97 / 100_000},
    ("calibrate", "CartPole-v1"): {"cc-disc": 5.0e-4, "cc-nn": 6.0e-4},
    ("calibrate", "MountainCar-v0"): {"cc-disc": 5.0e-4, "cc-nn": 6.0e-4},
    ("calibrate", "Acrobot-v1"): {"cc-disc": 5.0e-4, "cc-nn": 1.0e-3},
    ("calibrate", "LunarLander-v3"): {"cc-disc": 1.0e-3, "cc-nn": 1.5e-3},
    ("evaluate", "CartPole-v1"): {"none": 2.0e-3, "cc-disc": 2.1e-3, "cc-nn": 5.9e-3},
    ("evaluate", "MountainCar-v0"): {"none": 6.1e-4, "cc-disc": 6.5e-4, "cc-nn": 2.2e-3},
    ("evaluate", "Acrobot-v1"): {"none": 2.6e-3, "cc-disc": 2.7e-3, "cc-nn": 1.7e-2},
    ("evaluate", "LunarLander-v3"): {"none": 1.0e-1, "cc-disc": 1.0e-1, "cc-nn": 1.11e-1},
}  # fmt: skip


SCREEN = "screen"
"""The group kind of a model-provided agent's "train" job (:func:`screens`): it trains
nothing and runs the given model greedily for ``nominal_episodes`` episodes on the nominal env,
so its rate is per episode, of the uncalibrated policy (variant ``"none"``), and the rates of
trainings (per env step) neither price it nor are measured from it."""


def benchmark_rates(kind: str, env: str) -> dict[str, float]:
    """The benchmarks' rates of a group ``kind`` on ``env`` by variant (none: empty); a
    screening episode (:data:`SCREEN`) is an uncalibrated evaluation episode of the env."""
    if kind == SCREEN:
        per_episode = BENCHMARK_RATES.get(("evaluate", env), {}).get("none")
        return {} if per_episode is None else {"none": per_episode}
    return BENCHMARK_RATES.get((kind, env), {})


DRIVER_S_PER_JOB = 0.24
"""The driver's own seconds per job (claim, submit, record, ratios, MLflow): one process, so a
serial floor on the wall time; benchmarks/results/scheduler.md, 2 workers + MLflow."""


@dataclass(frozen=True)
class Group:
    kind: str  # a job kind, or SCREEN
    env: str
    variant: str  # algo (train), method (calibrate, evaluate; "none": uncalibrated, screen)


def screens(kind: str, payload: Mapping[str, Any]) -> bool:
    """Whether a job is a model-provided agent's screening: a train job given a ``model``."""
    return kind == "train" and payload.get("model") is not None


def units(kind: str, payload: Mapping[str, Any]) -> float:
    """A job's size: env steps (train), nominal episodes (a model-provided agent's train job,
    which only screens), transitions (calibrate), episodes (evaluate)."""
    if screens(kind, payload):
        return float(payload["nominal_episodes"])
    if kind == "train":
        return float(payload["hparams"]["total_timesteps"])
    if kind == "calibrate":
        return float(payload["transitions"])
    return float(len(payload["values"]) * payload["episodes"])


def group(kind: str, payload: Mapping[str, Any], methods: Mapping[str, str]) -> Group:
    """A job's group; ``methods``: calibrate job key -> its method (for evaluate jobs)."""
    if screens(kind, payload):
        return Group(SCREEN, payload["env"], "none")
    if kind == "train":
        return Group(kind, payload["env"], payload["algo"])
    if kind == "calibrate":
        return Group(kind, payload["env"], payload["method"])
    cal = payload.get("calibrator")
    return Group(kind, payload["env"], "none" if cal is None else methods.get(cal, "?"))


@dataclass(frozen=True)
class Rates:
    """CPU seconds per unit by group, measured in the store."""

    measured: dict[Group, list[float]]

    @classmethod
    def from_finished(cls, rows: Iterable[tuple[str, str, dict[str, Any], float]]) -> Rates:
        """Rates from finished jobs (key, kind, payload, CPU seconds), see queries.finished_jobs."""
        rows = list(rows)
        methods = {k: p["method"] for k, kind, p, _ in rows if kind == "calibrate"}
        measured: dict[Group, list[float]] = {}
        for _, kind, payload, seconds in rows:
            measured.setdefault(group(kind, payload, methods), []).append(
                seconds / max(units(kind, payload), 1.0)
            )
        return cls(measured)

    @functools.cached_property
    def medians(self) -> dict[Group, float]:
        """Each measured group's median rate, computed once (``rate`` runs once per job)."""
        return {h: statistics.median(rs) for h, rs in self.measured.items()}

    def rate(self, g: Group) -> tuple[float, str]:
        """(CPU seconds per unit, where it came from) for group ``g``; a screening not measured
        yet costs what the store's uncalibrated evaluation episodes of its env cost."""
        if g in self.medians:
            return self.medians[g], "store"
        alike = Group("evaluate", g.env, "none")
        if g.kind == SCREEN and alike in self.medians:
            return self.medians[alike], "store (uncalibrated evaluations)"
        others = {h: rs for h, rs in self.measured.items() if (h.kind, h.env) == (g.kind, g.env)}
        bench = benchmark_rates(g.kind, g.env)
        # another variant of this kind and env was measured: its rate times the benchmarks'
        # ratio of the two, so a cheap method is not priced as the env's most expensive one
        scaled = [self.medians[h] * bench[g.variant] / bench[h.variant]
                  for h in others if g.variant in bench and h.variant in bench]  # fmt: skip
        if scaled:
            return statistics.median(scaled), "store × benchmark ratio"
        if others:
            return statistics.median([r for rs in others.values() for r in rs]), "store (kind, env)"
        if g.variant in bench:
            return bench[g.variant], "benchmarks"
        return max(bench.values(), default=1.0e-3), "benchmarks (kind, env)"


@dataclass(frozen=True)
class JobEstimate:
    job: PlannedJob
    group: Group
    cpu_s: float
    source: str
    done: bool
    chunks: Chunks = 1  # the experiment's evaluation.chunks


def estimate(
    jobs: Sequence[tuple[PlannedJob, Chunks]], rates: Rates, done: set[str]
) -> list[JobEstimate]:
    """Each planned job's (with its experiment's ``evaluation.chunks``) expected CPU seconds;
    ``done``: keys already finished in the store."""
    methods = {j.key: j.payload["method"] for j, _ in jobs if j.kind == "calibrate"}
    out = []
    for j, chunks in jobs:
        g = group(j.kind, j.payload, methods)
        r, source = rates.rate(g)
        cpu_s = r * units(j.kind, j.payload)
        out.append(JobEstimate(j, g, cpu_s, source, j.key in done, chunks))
    return out


def split(e: JobEstimate, cpus: int) -> int:
    """How many ways an evaluation job splits on ``cpus`` CPUs when it runs alone."""
    if e.job.kind != "evaluate":
        return 1
    n_values = len(e.job.payload["values"])
    most = n_values if e.chunks == "auto" else int(e.chunks)
    return max(1, min(most, n_values, cpus))


def critical_path(estimates: Sequence[JobEstimate], cpus: int) -> float:
    """The longest chain of remaining jobs (parents before children), in seconds."""
    longest: dict[str, float] = {}
    for e in estimates:  # the planner lists parents first
        own = 0.0 if e.done else e.cpu_s / split(e, cpus)
        longest[e.job.key] = own + max((longest.get(p, 0.0) for p in e.job.parents), default=0)
    return max(longest.values(), default=0.0)


@dataclass(frozen=True)
class WallTime:
    cpus: int
    total_cpu_s: float
    critical_path_s: float
    driver_s: float = 0.0  # the driver's serial work: jobs x DRIVER_S_PER_JOB

    @property
    def seconds(self) -> float:
        return max(self.total_cpu_s / self.cpus, self.critical_path_s, self.driver_s)


def wall_time(estimates: Sequence[JobEstimate], cpus: int) -> WallTime:
    """Expected wall time of the remaining jobs on ``cpus`` CPUs: the largest of the CPU time
    over ``cpus``, the critical path, and the one driver's own work."""
    left = [e for e in estimates if not e.done]
    total = sum(e.cpu_s for e in left)
    return WallTime(cpus, total, critical_path(estimates, cpus), len(left) * DRIVER_S_PER_JOB)


def by_kind(estimates: Sequence[JobEstimate]) -> list[dict[str, Any]]:
    """One row per job kind: jobs, done, CPU seconds per job (mean), remaining CPU seconds,
    and where the rates came from."""
    rows = []
    for kind in JOB_KINDS:
        es = [e for e in estimates if e.job.kind == kind]
        if not es:
            continue
        rows.append(
            {
                "kind": kind,
                "jobs": len(es),
                "done": sum(e.done for e in es),
                "cpu_s_per_job": sum(e.cpu_s for e in es) / len(es),
                "remaining_cpu_s": sum(e.cpu_s for e in es if not e.done),
                "source": ", ".join(sorted({e.source for e in es})),
            }
        )
    return rows


def unique(jobs: Iterable[tuple[PlannedJob, Chunks]]) -> list[tuple[PlannedJob, Chunks]]:
    """Jobs by key, first occurrence kept (experiments share jobs: the same work once)."""
    seen: dict[str, tuple[PlannedJob, Chunks]] = {}
    for j, chunks in jobs:
        seen.setdefault(j.key, (j, chunks))
    return list(seen.values())


def after(estimates: Sequence[JobEstimate]) -> dict[str, list[str]]:
    """The DAG by kind: per kind, the kinds its jobs wait for."""
    kinds = {e.job.key: e.job.kind for e in estimates}
    deps: dict[str, set[str]] = {}
    for e in estimates:
        deps.setdefault(e.job.kind, set()).update(kinds.get(p, "?") for p in e.job.parents)
    return {k: sorted(v, key=JOB_KINDS.index) for k, v in deps.items()}
