"""Names to environments: ``"builtin"``, ``"libero_spatial"`` (a whole suite), ``"libero_spatial:5"`` (one task, by
id or name), LIBERO-Pro suites such as ``"libero_spatial_task"``, and ``"libero_plus:<category>"``."""

from dataclasses import dataclass

from . import pickplace
from .base import EnvConfig
from .libero_suites import UnknownTaskError, all_suites, suite_tasks


@dataclass(frozen=True)
class TaskRef:
    suite: str
    task: str  # task id (as text) for LIBERO, task name for the built-in suite
    instruction: str = ""

    @property
    def key(self) -> str:
        return f"{self.suite}:{self.task}"


def valid_suites() -> tuple[str, ...]:
    return (pickplace.SUITE, *all_suites(), "libero_plus:<category>")


def resolve_tasks(spec) -> list[TaskRef]:
    """A suite name, a ``suite:task`` string, a TaskRef, or a list of those."""
    if isinstance(spec, TaskRef):
        return [spec]
    if not isinstance(spec, str):
        return [t for s in spec for t in resolve_tasks(s)]
    suite, _, task = spec.partition(":")
    if suite == pickplace.SUITE:
        names = [task] if task else list(pickplace.TASKS)
        for n in names:
            if n not in pickplace.TASKS:
                raise UnknownTaskError(f"unknown built-in task {n!r}; valid: {', '.join(pickplace.TASKS)}")
        return [TaskRef(suite, n) for n in names]
    if suite == "libero_plus":
        from .libero_plus import libero_plus_tasks

        return libero_plus_tasks(task)
    if suite not in all_suites():
        raise UnknownTaskError(f"unknown suite {suite!r}; valid: {', '.join(valid_suites())}")
    tasks = suite_tasks(suite)
    if task:
        from .libero_suites import get_task

        tasks = [get_task(suite, int(task) if task.isdigit() else task)]
    return [TaskRef(suite, str(t.task_id), t.instruction) for t in tasks]


def make_env(ref: TaskRef, config: EnvConfig | None = None):
    config = config or EnvConfig()
    if ref.suite == pickplace.SUITE:
        return pickplace.PickPlaceEnv(config, ref.task)
    from .libero_env import LiberoEnv

    return LiberoEnv(ref.suite, int(ref.task), config)
