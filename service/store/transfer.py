"""Export experiments from a results database into a bundle and import a bundle into any
database (SQLite or PostgreSQL): the rows and artefacts (docs/store.md#bundles); the file
format itself is :mod:`service.store.bundle`.

Export takes the experiments' jobs (every job each one links, shared ones once), their
dependencies and result rows, and the artefacts of the done ones, an agent as its inference
weights (:mod:`ccalib.agents.inference`). Rows are written in a fixed order with exact
floats, so exporting the same content from any database gives the same bytes.

Import checks the bundle (:func:`service.store.bundle.read_bundle`), then every job's key
against the content key of its kind and payload, then, in one transaction, every conflict
with the database: a job of the same key whose kind or payload differs, a job done there
whose results differ from the bundle's, a job running there, an experiment of the same name
and another spec. Any of them refuses the whole import with nothing written. Otherwise it
adds what the database lacks: new jobs with their rows, known jobs that are not done (they
take the bundle's results), experiments and their links and ratios; a job done there is left
alone. The artefacts of the jobs it adds are written (atomically, content-keyed) before the
commit, as a driver records a job (docs/architecture.md#only-the-driver-writes), and the files
it created are removed again if the commit fails: a done row never points at a missing file.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.store.artefacts import ArtefactStore
from service.store.bundle import Bundle, BundleError, canonical, sha256
from service.store.database import DONE, RUNNING, Store, upsert
from service.store.tables import (
    Agent,
    Calibrator,
    Evaluation,
    Experiment,
    ExperimentJob,
    Job,
    JobDependency,
    Ratio,
)

NOT_DONE = ("pending", "failed", "blocked")
JOB_TIMES = ("created_at", "started_at", "finished_at")
AGENT_COLS = ("job_key", "env", "physics", "algo", "seed", "hyperparameters", "nominal_return",
              "nominal_episodes", "train_seconds", "environment")  # fmt: skip
CAL_COLS = ("job_key", "agent_key", "method", "params", "n_transitions", "fit_seconds",
            "summary")  # fmt: skip
# (column, type) of the CSV tables; "str?" may be empty (NULL)
EVAL_CSV = (("job_key", "str"), ("agent_key", "str"), ("calibrator_key", "str?"),
            ("shift_param", "str"), ("shift_value", "float"), ("episodes", "int"),
            ("mean_return", "float"), ("std_return", "float"), ("action_change", "float"),
            ("fallback", "float"))  # fmt: skip
RATIO_CSV = (("experiment", "str"), ("env", "str"), ("algo", "str"), ("seed", "int"),
             ("method", "str"), ("calibrator_key", "str"), ("shift_param", "str"),
             ("shift_value", "float"), ("mu_calibrated", "float"), ("mu_uncalibrated", "float"),
             ("r_min", "float"), ("ratio", "float?"), ("below_r_min", "bool"))  # fmt: skip
# what of a done job's results must agree for a bundle's job to be the database's
MEASURED = ("train_seconds", "fit_seconds", "environment")


# ---- paths of a job's artefacts (the workspace's and the bundle's alike) ----


def model_path(key: str) -> str:
    return f"models/{key}.zip"


def curve_path(key: str) -> str:
    return f"models/{key}.curve.json"


def calibrator_dir(key: str) -> str:
    return f"calibrators/{key}"


def coverage_path(key: str) -> str:
    return f"coverage/{key}.npz"


def returns_path(key: str) -> str:
    return f"returns/{key}.npz"


# ---- cells ----


def _time(at: datetime | None) -> str | None:
    return None if at is None else at.isoformat()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # the shortest text that reads back as the same float
    return str(value)


def _csv(columns: Iterable[str], rows: Iterable[dict[str, Any]]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = list(columns)
    w.writerow(cols)
    for row in rows:
        w.writerow([_cell(row[c]) for c in cols])
    return buf.getvalue().encode()


def _parse(value: str, kind: str, where: str) -> Any:
    if kind.endswith("?") and value == "":
        return None
    base = kind.rstrip("?")
    try:
        if base == "float":
            return float(value)
        if base == "int":
            return int(value)
        if base == "bool":
            return {"true": True, "false": False}[value]
    except (ValueError, KeyError):
        raise BundleError(where, f"{value!r} is not a {base}") from None
    if base == "str" and not value:
        raise BundleError(where, "empty")
    return value


def read_csv(bundle: Bundle, path: str, spec: tuple[tuple[str, str], ...]) -> list[dict[str, Any]]:
    """The rows of a CSV table of the bundle, each cell parsed by ``spec``'s types."""
    reader = csv.reader(io.StringIO(bundle.text(path)))
    header = next(reader, [])
    if header != [c for c, _ in spec]:
        raise BundleError(path, f"columns {header}; allowed: {[c for c, _ in spec]}")
    rows = []
    for n, cells in enumerate(reader, start=2):
        if len(cells) != len(spec):
            raise BundleError(f"{path} line {n}", f"{len(cells)} cells; {len(spec)} expected")
        rows.append(
            {c: _parse(v, t, f"{path} line {n} {c}") for (c, t), v in zip(spec, cells, strict=True)}
        )
    return rows


# ---- export ----


@dataclass
class Exported:
    """What :func:`export_files` gathered: the manifest's content and the bundle's files."""

    manifest: dict[str, Any]
    files: dict[str, bytes]
    agents: int = 0
    agent_bytes: int = 0  # the agents' inference weights
    source_agent_bytes: int = 0  # the same agents' files in the workspace


def _job_dict(job: Job, parents: list[str]) -> dict[str, Any]:
    status = "pending" if job.status == RUNNING else job.status  # a lease means nothing elsewhere
    return {
        "key": job.key, "kind": job.kind, "status": status, "payload": job.payload,
        "parents": sorted(parents), "attempts": job.attempts, "error": job.error,
        **{t: _time(getattr(job, t)) for t in JOB_TIMES},
        "duration_s": job.duration_s, "node_id": job.node_id, "worker_pid": job.worker_pid,
    }  # fmt: skip


def _job_closure(s: Session, experiment_ids: list[int]) -> list[str]:
    keys = s.scalars(
        select(ExperimentJob.job_key).where(ExperimentJob.experiment_id.in_(experiment_ids))
    )
    return sorted(set(keys))


def export_files(
    store: Store, art: ArtefactStore, names: list[str], versions: dict[str, Any]
) -> Exported:
    """The bundle of experiments ``names`` (each must exist: BundleError naming it);
    ``versions`` (``ccalib_version``, ``semantics_version``) go into the manifest."""
    from ccalib.agents.inference import pack

    files: dict[str, bytes] = {}
    with store.session() as s:
        exps = []
        for name in names:
            exp = s.scalar(select(Experiment).where(Experiment.name == name))
            if exp is None:
                raise BundleError(name, f"no such experiment in {store.url}")
            exps.append(exp)
        exps.sort(key=lambda e: e.name)
        ids = [e.id for e in exps]
        keys = _job_closure(s, ids)
        jobs = {j.key: j for j in _in(s, Job, Job.key, keys)}
        parents: dict[str, list[str]] = {k: [] for k in keys}
        for dep in _in(s, JobDependency, JobDependency.job_key, keys):
            parents[dep.job_key].append(dep.parent_key)
        links = list(s.scalars(select(ExperimentJob).where(ExperimentJob.experiment_id.in_(ids))))
        done = [k for k in keys if jobs[k].status == DONE]
        agents = sorted(_in(s, Agent, Agent.job_key, done), key=lambda a: a.job_key)
        cals = sorted(_in(s, Calibrator, Calibrator.job_key, done), key=lambda c: c.job_key)
        evals = sorted(
            _in(s, Evaluation, Evaluation.job_key, done), key=lambda e: (e.job_key, e.shift_value)
        )
        name_of = {e.id: e.name for e in exps}
        ratios = [
            {"experiment": name_of[r.experiment_id], **{c: getattr(r, c) for c, _ in RATIO_CSV[1:]}}
            for r in s.scalars(select(Ratio).where(Ratio.experiment_id.in_(ids)))
        ]
    by_exp: dict[int, list[ExperimentJob]] = {}
    for link in links:
        by_exp.setdefault(link.experiment_id, []).append(link)
    experiments = [
        {
            "name": e.name, "spec": e.spec, "spec_hash": e.spec_hash, "status": e.status,
            "created_at": _time(e.created_at), "updated_at": _time(e.updated_at),
            "jobs": [{"key": link.job_key, "label": link.label, "skipped": link.skipped}
                     for link in sorted(by_exp.get(e.id, []), key=lambda x: x.job_key)],
        }
        for e in exps
    ]  # fmt: skip
    files["experiments.json"] = canonical(experiments)
    files["jobs.json"] = canonical([_job_dict(jobs[k], parents[k]) for k in keys])
    files["agents.json"] = canonical([{c: getattr(a, c) for c in AGENT_COLS} for a in agents])
    files["calibrators.json"] = canonical([{c: getattr(c_, c) for c in CAL_COLS} for c_ in cals])
    files["evaluations.csv"] = _csv(
        [c for c, _ in EVAL_CSV], ({c: getattr(e, c) for c, _ in EVAL_CSV} for e in evals)
    )
    ratios.sort(key=lambda r: (r["experiment"], r["calibrator_key"], r["shift_value"]))
    files["ratios.csv"] = _csv([c for c, _ in RATIO_CSV], ratios)
    out = Exported({}, files)
    for a in agents:
        blob = art.read(a.model_uri)
        packed = pack(blob, model_path(a.job_key))
        files[model_path(a.job_key)] = packed
        out.agents += 1
        out.agent_bytes += len(packed)
        out.source_agent_bytes += len(blob)
        curve = art.path(a.model_uri).with_suffix(".curve.json")
        if curve.exists():
            files[curve_path(a.job_key)] = curve.read_bytes()
    for c in cals:
        for fname, blob in art.read_dir(c.artefact_uri).items():
            files[f"{calibrator_dir(c.job_key)}/{fname}"] = blob
        cov = art.path(coverage_path(c.job_key))
        if cov.exists():
            files[coverage_path(c.job_key)] = cov.read_bytes()
    for uri in sorted({e.returns_uri for e in evals}):
        key = Path(uri).stem
        files[returns_path(key)] = art.read(uri)
    out.manifest = {
        **versions,
        "experiments": [{"name": e["name"], "spec_hash": e["spec_hash"]} for e in experiments],
        "jobs": {k: jobs[k].kind for k in keys},
        "environments": {a.job_key: a.environment for a in agents},
    }
    return out


def _in(s: Session, model: Any, column: Any, keys: list[str]) -> list[Any]:
    """Rows of ``model`` whose ``column`` is one of ``keys``, 500 keys a query."""
    out: list[Any] = []
    for i in range(0, len(keys), 500):
        out.extend(s.scalars(select(model).where(column.in_(keys[i : i + 500]))))
    return out


# ---- import ----


@dataclass
class Imported:
    """What :func:`import_bundle` did."""

    experiments_new: list[str] = field(default_factory=list)
    experiments_known: list[str] = field(default_factory=list)
    jobs_new: int = 0
    jobs_filled: int = 0  # known but not done: they took the bundle's results
    jobs_left: int = 0  # done already: left alone
    files: int = 0


@dataclass
class _Rows:
    """A bundle's rows, checked, by job key."""

    experiments: list[dict[str, Any]]
    jobs: dict[str, dict[str, Any]]
    agents: dict[str, dict[str, Any]]
    cals: dict[str, dict[str, Any]]
    evals: dict[str, list[dict[str, Any]]]
    ratios: list[dict[str, Any]]


def _rows(bundle: Bundle) -> _Rows:
    """The bundle's tables parsed and checked against each other and the content keys."""
    from ccalib import SEMANTICS_VERSION
    from service.keys import content_key

    semantics = bundle.manifest.get("semantics_version", SEMANTICS_VERSION)
    jobs_list = _list(bundle, "jobs.json")
    jobs: dict[str, dict[str, Any]] = {}
    for job in jobs_list:
        key = job.get("key")
        where = f"jobs.json job {key}"
        if job.get("kind") not in ("train", "calibrate", "evaluate"):
            raise BundleError(where, f"kind {job.get('kind')!r}")
        if not isinstance(job.get("payload"), dict):
            raise BundleError(where, "no payload object")
        want = content_key({"kind": job["kind"], "semantics": semantics, "payload": job["payload"]})
        if key != want:
            raise BundleError(where, "its key is not the content key of its kind and payload")
        if job.get("status") not in (DONE, *NOT_DONE):
            raise BundleError(where, f"status {job.get('status')!r}")
        jobs[key] = job
    for key, job in jobs.items():
        for p in job.get("parents", []):
            if p not in jobs:
                raise BundleError(f"jobs.json job {key}", f"parent {p} is not in the bundle")
    if sorted(jobs) != sorted(bundle.manifest.get("jobs", {})):
        raise BundleError("manifest.json", "its job keys are not jobs.json's")

    def result_of(kind: str, table: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for row in rows:
            key = row.get("job_key")
            job = jobs.get(key)  # type: ignore[arg-type]
            if job is None or job["kind"] != kind or job["status"] != DONE:
                raise BundleError(f"{table} row {key}", f"not a done {kind} job of the bundle")
            out[key] = row  # type: ignore[index]
        return out

    agents = result_of("train", "agents.json", _list(bundle, "agents.json"))
    cals = result_of("calibrate", "calibrators.json", _list(bundle, "calibrators.json"))
    evals: dict[str, list[dict[str, Any]]] = {}
    for row in read_csv(bundle, "evaluations.csv", EVAL_CSV):
        result_of("evaluate", "evaluations.csv", [row])
        evals.setdefault(row["job_key"], []).append(row)
    for key, job in jobs.items():
        if job["status"] != DONE:
            continue
        have = {"train": agents, "calibrate": cals, "evaluate": evals}[job["kind"]]
        if key not in have:
            raise BundleError(f"jobs.json job {key}", "done, but its result rows are missing")
        needed = {"train": [model_path(key)], "calibrate": [], "evaluate": [returns_path(key)]}
        for path in needed[job["kind"]]:
            if path not in bundle.files:
                raise BundleError(path, "missing: the artefact of a done job")
        if job["kind"] == "calibrate" and not _under(bundle, calibrator_dir(key)):
            raise BundleError(calibrator_dir(key), "missing: the files of a done calibrator")
    experiments = _list(bundle, "experiments.json")
    names = {e.get("name") for e in experiments}
    for e in experiments:
        for link in e.get("jobs", []):
            if link.get("key") not in jobs:
                raise BundleError(
                    f"experiments.json {e.get('name')}",
                    f"job {link.get('key')} is not in the bundle",
                )
    ratios = read_csv(bundle, "ratios.csv", RATIO_CSV)
    for r in ratios:
        if r["experiment"] not in names or r["calibrator_key"] not in cals:
            raise BundleError(
                "ratios.csv",
                f"a ratio of {r['experiment']} / {r['calibrator_key']} that the bundle does not hold",
            )
    return _Rows(experiments, jobs, agents, cals, evals, ratios)  # fmt: skip


def _list(bundle: Bundle, path: str) -> list[dict[str, Any]]:
    data = bundle.json(path)
    if not isinstance(data, list) or not all(isinstance(x, dict) for x in data):
        raise BundleError(path, "not a list of objects")
    return data


def _under(bundle: Bundle, folder: str) -> dict[str, bytes]:
    return {p.rsplit("/", 1)[1]: b for p, b in bundle.files.items() if p.startswith(folder + "/")}


def _when(text: str | None) -> datetime | None:
    return None if text is None else datetime.fromisoformat(text)


def _results(s: Session, art: ArtefactStore, keys: list[str]) -> dict[str, Any]:
    """A comparable digest of the database's results of done jobs ``keys`` (measurements
    such as train_seconds left out; an agent by its inference weights' sha256)."""
    from ccalib.agents.inference import pack

    out: dict[str, Any] = {}
    for a in _in(s, Agent, Agent.job_key, keys):
        row = {c: getattr(a, c) for c in AGENT_COLS if c not in MEASURED}
        out[a.job_key] = {**row, "weights": sha256(pack(art.read(a.model_uri), a.model_uri))}
    for c in _in(s, Calibrator, Calibrator.job_key, keys):
        row = {k: getattr(c, k) for k in CAL_COLS if k not in MEASURED}
        files = {n: sha256(b) for n, b in art.read_dir(c.artefact_uri).items()}
        out[c.job_key] = {**row, "files": files}
    for e in sorted(_in(s, Evaluation, Evaluation.job_key, keys), key=lambda e: e.shift_value):
        out.setdefault(e.job_key, []).append({c: getattr(e, c) for c, _ in EVAL_CSV})
    return out


def _bundle_results(bundle: Bundle, rows: _Rows, keys: list[str]) -> dict[str, Any]:
    """:func:`_results`' digest of the bundle's own results of ``keys``."""
    out: dict[str, Any] = {}
    for key in keys:
        if key in rows.agents:
            row = {c: rows.agents[key].get(c) for c in AGENT_COLS if c not in MEASURED}
            out[key] = {**row, "weights": sha256(bundle.files[model_path(key)])}
        elif key in rows.cals:
            row = {c: rows.cals[key].get(c) for c in CAL_COLS if c not in MEASURED}
            files = {n: sha256(b) for n, b in _under(bundle, calibrator_dir(key)).items()}
            out[key] = {**row, "files": files}
        else:
            out[key] = sorted(rows.evals.get(key, []), key=lambda e: e["shift_value"])
    return out


def import_bundle(store: Store, art: ArtefactStore, bundle: Bundle) -> Imported:
    """Import ``bundle`` (already read and checked) into ``store`` and the artefacts ``art``
    (the module docstring); BundleError naming the conflict, nothing written, otherwise."""
    rows = _rows(bundle)
    done = Imported()
    created: list[Path] = []
    try:
        with store.session() as s:
            _import(s, art, bundle, rows, done, created)
    except BaseException:
        for path in created:  # the files this import created: no row refers to them
            path.unlink(missing_ok=True)
        raise
    done.files = len(created)
    return done


def _conflicts(
    s: Session, art: ArtefactStore, bundle: Bundle, rows: _Rows
) -> tuple[set[str], set[str], dict[str, int]]:
    """(keys to add, keys to fill, the ids of the experiments known); BundleError naming the
    first conflict."""
    keys = sorted(rows.jobs)
    known = {j.key: j for j in _in(s, Job, Job.key, keys)}
    for key, job in known.items():
        mine = rows.jobs[key]
        if job.kind != mine["kind"] or job.payload != mine["payload"]:
            raise BundleError(f"job {key}", "the database holds another job under this key")
        if job.status == RUNNING:
            raise BundleError(f"job {key}", f"running in the database (lease {job.lease_owner})")
    done_there = sorted(k for k, j in known.items() if j.status == DONE)
    both = [k for k in done_there if rows.jobs[k]["status"] == DONE]
    if both:
        theirs, mine = _results(s, art, both), _bundle_results(bundle, rows, both)
        for key in both:
            if canonical(theirs.get(key)) != canonical(mine.get(key)):
                raise BundleError(
                    f"job {key}",
                    f"{rows.jobs[key]['kind']} job done in the database with other results "
                    "than the bundle's (another agent under the same key: trained on other "
                    "CPU kernels?)",
                )
    exp_ids: dict[str, int] = {}
    for e in rows.experiments:
        there = s.scalar(select(Experiment).where(Experiment.name == e["name"]))
        if there is None:
            continue
        if there.spec_hash != e["spec_hash"]:
            raise BundleError(
                f"experiment {e['name']}",
                "the database has an experiment of this name with another spec",
            )
        exp_ids[e["name"]] = there.id
    new = {k for k in keys if k not in known}
    fill = {k for k, j in known.items() if j.status != DONE and rows.jobs[k]["status"] == DONE}
    return new, fill, exp_ids


def _import(
    s: Session, art: ArtefactStore, bundle: Bundle, rows: _Rows, done: Imported,
    created: list[Path],
) -> None:  # fmt: skip
    new, fill, exp_ids = _conflicts(s, art, bundle, rows)
    done.jobs_new, done.jobs_filled = len(new), len(fill)
    done.jobs_left = len(rows.jobs) - len(new) - len(fill)
    job_rows = []
    for key in sorted(new):
        j = rows.jobs[key]
        job_rows.append({
            "key": key, "kind": j["kind"], "status": j["status"], "payload": j["payload"],
            "attempts": j.get("attempts", 0), "error": j.get("error"),
            **{t: _when(j.get(t)) for t in JOB_TIMES},
            "duration_s": j.get("duration_s"), "node_id": j.get("node_id"),
            "worker_pid": j.get("worker_pid"),
        })  # fmt: skip
    if any(r["created_at"] is None for r in job_rows):
        raise BundleError("jobs.json", "a job without created_at")
    upsert(s, Job, job_rows, ["key"], update_existing=False)
    for key in sorted(fill):  # known, not done: only while it is still not done
        j = rows.jobs[key]
        res = s.execute(
            update(Job)
            .where(Job.key == key, Job.status.in_(NOT_DONE))
            .values(
                status=DONE, error=None, lease_owner=None, lease_expires_at=None,
                started_at=_when(j.get("started_at")), finished_at=_when(j.get("finished_at")),
                duration_s=j.get("duration_s"), node_id=j.get("node_id"),
                worker_pid=j.get("worker_pid"),
            )
        )  # fmt: skip
        if getattr(res, "rowcount", 0) != 1:
            raise BundleError(f"job {key}", "claimed in the database while importing")
    deps = [{"job_key": k, "parent_key": p} for k in sorted(new) for p in rows.jobs[k]["parents"]]
    upsert(s, JobDependency, deps, ["job_key", "parent_key"], update_existing=False)
    adding = new | fill
    upsert(s, Agent, [
        {**{c: rows.agents[k].get(c) for c in AGENT_COLS}, "model_uri": model_path(k)}
        for k in sorted(adding) if k in rows.agents
    ], ["job_key"])  # fmt: skip
    upsert(s, Calibrator, [
        {**{c: rows.cals[k].get(c) for c in CAL_COLS}, "artefact_uri": calibrator_dir(k)}
        for k in sorted(adding) if k in rows.cals
    ], ["job_key"])  # fmt: skip
    upsert(s, Evaluation, [
        {**e, "returns_uri": returns_path(k)}
        for k in sorted(adding) for e in rows.evals.get(k, [])
    ], ["job_key", "shift_value"])  # fmt: skip
    for e in rows.experiments:
        exp_id = exp_ids.get(e["name"])
        if exp_id is None:
            exp = Experiment(
                name=e["name"], spec=e["spec"], spec_hash=e["spec_hash"], status=e["status"],
                created_at=_when(e["created_at"]), updated_at=_when(e["updated_at"]),
            )  # fmt: skip
            s.add(exp)
            s.flush()
            exp_id = exp.id
            done.experiments_new.append(e["name"])
        else:
            done.experiments_known.append(e["name"])
        exp_ids[e["name"]] = exp_id
        links = [{"experiment_id": exp_id, "job_key": link["key"], "label": link.get("label"),
                  "skipped": bool(link.get("skipped"))} for link in e["jobs"]]  # fmt: skip
        upsert(s, ExperimentJob, links, ["experiment_id", "job_key"], update_existing=False)
    upsert(s, Ratio, [
        {"experiment_id": exp_ids[r["experiment"]], **{k: v for k, v in r.items() if k != "experiment"}}
        for r in rows.ratios
    ], ["experiment_id", "calibrator_key", "shift_value"], update_existing=False)  # fmt: skip
    s.flush()  # every constraint is checked before a file is written
    _place(art, bundle, rows, adding, created)


def _place(
    art: ArtefactStore, bundle: Bundle, rows: _Rows, keys: set[str], created: list[Path]
) -> None:
    """Write the artefacts of jobs ``keys`` into the workspace, each atomically; ``created``
    collects the files that did not exist before (removed if the import fails)."""
    paths: list[str] = []
    for key in sorted(keys):
        kind = rows.jobs[key]["kind"]
        if kind == "train":
            paths += [model_path(key), curve_path(key)]
        elif kind == "calibrate":
            paths += [p for p in bundle.files if p.startswith(calibrator_dir(key) + "/")]
            paths.append(coverage_path(key))
        else:
            paths.append(returns_path(key))
    write: Callable[[str, bytes], Path] = art.write
    for rel in sorted(paths):
        if rel not in bundle.files:
            continue
        existed = art.path(rel).exists()
        path = write(rel, bundle.files[rel])
        if not existed:
            created.append(path)
