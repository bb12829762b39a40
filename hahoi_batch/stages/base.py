"""What a stage is: one declaration per stage module, run by the runner's one generic step.

A stage module holds its algorithm's entry point, its typed config (in a light ``*_config``
module, so a job file loads without the algorithm's libraries) and one ``Stage`` declaration:
its name, the stage outputs it reads, the type it stores, which inputs it applies to, where its
config sits in the job and the function that runs it. ``stages.graph.GRAPH`` lists the
declarations in order; the runner (``runner.pipeline`` in one process, ``runner.driver`` on Ray)
iterates that list and does the caching, retries and failure records for every stage alike.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hahoi_batch.configbase import Resources, StageConfig
from hahoi_batch.video import InputError

SEQUENCE = "sequence"
"""In ``Stage.needs``: the sequence so far, whichever stage gave it (synth, kinematic, ...)."""


class UnsupportedInput(InputError):
    """This version has no stage that can handle the input (or the job disabled the one it needs)."""


class SetupError(InputError):
    """A stage cannot run on this machine (e.g. model files not pulled): retrying will not help."""


@dataclass
class StageInput:
    """What a stage's ``run`` gets for one sequence.

    record: the sequence's ``runner.record.SequenceRecord`` (ids, source, keys, QC so far);
    config: the stage's config (None for a stage without parameters); job: the ``config.Job``
    (body model, work dir); key: the content key this run's output is stored under; load: the
    stored output of an upstream stage by name (``SEQUENCE``: the sequence so far); body: the
    job's body model, loaded on first use.
    """

    record: Any
    config: StageConfig | None
    job: Any
    key: str
    load: Callable[[str], Any]
    _body: Callable[[], Any] = field(repr=False, default=lambda: None)

    @property
    def body(self):
        return self._body()

    @property
    def work_dir(self) -> Path:
        return Path(self.job.work_path)


@dataclass(frozen=True)
class Stage:
    """One step of the per-sequence graph.

    name: the stage's name (store folder, report key, ``job.stages`` field when ``config``).
    output: the stored type (a dataclass ``npz`` can write); ``gives_sequence``: the output is the
    dataset's ``structures.Sequence`` from here on (later stages read it as ``SEQUENCE``).
    run: ``StageInput -> output``; with ``batch``, ``list[StageInput] -> list[output]`` for
    several sequences in one task (``config.batch_size`` of them; must be the graph's last stage).
    needs: upstream stages whose outputs ``run`` reads; their keys make this stage's key, so a
    changed upstream output means a new run. A stage without needs is keyed by the input's bytes.
    applies: whether the stage runs for an input kind ("video", "synth").
    config: the stage's config class; the job's ``stages.<name>`` (its defaults when the job has
    no such field). Its parameters enter the key, its resources place the task, ``enabled:
    false`` skips the stage. None: a stage without parameters.
    uses_body: the body model enters the key. qc: the output's QC figures for the record.
    resources: where a stage without a config runs.
    """

    name: str
    output: type
    run: Callable[..., Any]
    needs: tuple[str, ...] = ()
    applies: Callable[[str], bool] = lambda kind: True
    config: type[StageConfig] | None = None
    uses_body: bool = True
    gives_sequence: bool = False
    batch: bool = False
    qc: Callable[[Any], dict] | None = None
    resources: Resources = Resources()

    def config_of(self, job) -> StageConfig | None:
        if self.config is None:
            return None
        return getattr(job.stages, self.name, None) or self.config()

    def enabled(self, job) -> bool:
        cfg = self.config_of(job)
        return cfg is None or cfg.enabled

    def resources_of(self, job) -> Resources:
        cfg = self.config_of(job)
        return self.resources if cfg is None else cfg.resources

    def batch_size(self, job) -> int:
        return int(getattr(self.config_of(job), "batch_size", 1)) if self.batch else 1


def check_graph(graph: Sequence[Stage]) -> None:
    """Raise ValueError unless names are unique, every need comes earlier and only the last stage batches."""
    seen: set[str] = set()
    for i, st in enumerate(graph):
        if st.name in seen or st.name == SEQUENCE:
            raise ValueError(f"stage graph: duplicate or reserved stage name {st.name!r}")
        for need in st.needs:
            if need != SEQUENCE and need not in seen:
                raise ValueError(f"stage graph: {st.name!r} needs {need!r}, which does not come before it")
        if st.batch and i != len(graph) - 1:
            raise ValueError(f"stage graph: only the last stage may batch sequences ({st.name!r} is not last)")
        seen.add(st.name)
