"""What a study measures, as plain data: datasets, trained models, evaluation setups.

A :class:`Plan` is a study at one preset: per task the demonstrations to collect, the
models to train (:class:`Cell`: task, policy, K demonstrations, seed, training length),
the setups every model is evaluated on (:class:`EvalSetup`) and how (episodes, seeds,
selection of the best seeds). The studies (:mod:`kinbi.experiments.studies`) build plans;
:mod:`kinbi.experiments.runner` executes them through the step cache.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from kinbi.errors import ConfigError


@dataclass(frozen=True)
class EvalSetup:
    """Where a model is rolled out.

    Attributes:
        label: the name results and figures use (``lift``, ``lift_rotated``,
            ``T(0 -0.35 0 -90)``).
        task: the evaluation task (``None``: the task the model was trained on).
        transform: a global scene transform ``(x, y, z, yaw_deg)`` [m, m, m, deg] on top
            of the task's own (``None``: none).
        episodes: rollouts per model on this setup (``None``: the plan's
            ``eval_episodes``).
        arm: the rig's arm type(s) (``ur5``, ``panda+ur5``; ``None``: the training
            data's).
        backend: the tracker backend (``osc``, ``ik``; ``None``: the plan's).
        seed: first rollout seed (``None``: the plan's ``eval_seed``), e.g. the validation
            seeds 200 000, ... on which a study chooses its settings, apart from the
            evaluation seeds 100 000, ... it reports.
    """

    label: str
    task: str | None = None
    transform: tuple[float, float, float, float] | None = None
    episodes: int | None = None
    arm: str | None = None
    backend: str | None = None
    seed: int | None = None

    @classmethod
    def from_text(cls, text: str) -> EvalSetup:
        """A transform given as ``"x y z yaw_deg"`` (the CLI's ``--transform``)."""
        try:
            values = tuple(float(v) for v in text.split())
        except ValueError:
            values = ()
        if len(values) != 4:
            raise ConfigError(f"--transform must be 'x y z yaw_deg', got {text!r}")
        from kinbi.limits import check_transform

        check_transform(text, values)
        return cls(label="T(" + " ".join(f"{v:g}" for v in values) + ")", transform=values)

    def with_episodes(self, episodes: int | None) -> EvalSetup:
        return replace(self, episodes=episodes)

    def transform_text(self) -> str | None:
        return None if self.transform is None else " ".join(f"{v:g}" for v in self.transform)


@dataclass(frozen=True)
class TrainSettings:
    """Optimisation and network settings shared by every model of a plan.

    Attributes:
        batch_size: minibatch (clipped to the windows of a tiny dataset, e.g. one demo).
        lr: peak AdamW learning rate of the cosine schedule.
        warmup_epochs: linear warm-up, at most a twentieth of the run (at least one epoch
            of runs longer than one): 5 of 300-3 000 epochs as in the thesis, 1 of a short
            step-budget run's 9.
        periodic_eval_episodes: rollouts of each periodic evaluation during training, whose
            best checkpoint is the one evaluated in full (0: no periodic evaluation; the
            final weights are evaluated).
        periodic_evals: periodic evaluations per training run (every ``epochs / n``).
        policy: :class:`~kinbi.learn.policies.base.PolicyConfig` fields other than
            ``kind`` (empty: the thesis's appendix B defaults).
        ema_power: the EMA's warm-up power (:mod:`kinbi.learn.ema`; 0: constant decay,
            what the ``cpu`` preset's models were trained with).
        compile: train with the loss compiled (``torch.compile``; not in the cache key).
    """

    batch_size: int = 128
    lr: float = 1e-4
    warmup_epochs: int = 5
    periodic_eval_episodes: int = 0
    periodic_evals: int = 10
    policy: tuple[tuple[str, int | float], ...] = ()
    ema_power: float = 0.75
    compile: bool = False

    def warmup(self, epochs: int) -> int:
        """Warm-up epochs of a run of ``epochs`` (see ``warmup_epochs``)."""
        if epochs <= 1:
            return 0
        return min(self.warmup_epochs, max(1, epochs // 20))

    def eval_every(self, epochs: int) -> int:
        """Epochs between periodic evaluations (0: none)."""
        if self.periodic_eval_episodes <= 0:
            return 0
        return max(1, epochs // max(1, self.periodic_evals))


CELL_TRAIN_FIELDS = frozenset({"batch_size", "lr", "warmup_epochs", "ema_power"})
"""The :class:`TrainSettings` fields one cell may set apart from its plan."""


@dataclass(frozen=True)
class Cell:
    """One model to train.

    Attributes:
        task: training task.
        policy: ``dp``, ``fm``, ``actionflow`` or ``noipa``.
        demos: K, train on the first K demonstrations of the task's dataset.
        seed: training seed (initial weights, data order, noise).
        epochs: training epochs; or ``None`` and ``step_budget`` set: as many epochs as
            make about ``step_budget`` optimiser steps on this K (at least one).
        step_budget: see ``epochs``.
        variant: :class:`~kinbi.learn.policies.base.PolicyConfig` fields that differ from
            the plan's (e.g. ``(("noise", "thesis"),)``, ``(("action_horizon", 8),)``), for
            comparisons of one policy's variants.
        pose_limits: this cell's evaluation limits on pose targets (None: the plan's).
        train: :class:`TrainSettings` fields that differ from the plan's (e.g.
            ``(("batch_size", 32), ("lr", 1e-3))``), for comparisons of training recipes.
    """

    task: str
    policy: str
    demos: int
    seed: int
    epochs: int | None = None
    step_budget: int | None = None
    variant: tuple[tuple[str, str | int], ...] = ()
    pose_limits: str | None = None
    train: tuple[tuple[str, int | float], ...] = ()

    def __post_init__(self) -> None:
        if (self.epochs is None) == (self.step_budget is None):
            raise ConfigError(f"{self}: give exactly one of epochs and step_budget")
        if self.demos < 1 or (self.epochs or self.step_budget or 0) < 1:
            raise ConfigError(f"{self}: demos, epochs and step_budget must be >= 1")
        unknown = sorted({k for k, _ in self.train} - CELL_TRAIN_FIELDS)
        if unknown:
            raise ConfigError(f"{self}: a cell may set the training fields "
                              f"{sorted(CELL_TRAIN_FIELDS)}, not {unknown}")

    def settings(self, plan_settings: TrainSettings) -> TrainSettings:
        """The plan's training settings with this cell's ``train`` fields."""
        fields: dict[str, Any] = dict(self.train)  # names checked in __post_init__
        return replace(plan_settings, **fields) if self.train else plan_settings

    @property
    def name(self) -> str:
        """The policy as results name it: ``actionflow``, or with its variant and limits,
        ``actionflow[ipa=points,pose_limits=none]``."""
        extra = [f"{k}={v}" for k, v in self.variant + self.train]
        if self.pose_limits is not None:
            extra.append(f"pose_limits={self.pose_limits}")
        return f"{self.policy}[{','.join(extra)}]" if extra else self.policy


@dataclass(frozen=True)
class Plan:
    """A study at one preset (see the module docstring).

    Attributes:
        study, preset: names.
        description: what the preset runs and what it costs (shown by the CLI).
        collect: per task, the demonstrations to collect (>= every K trained on it).
        cells: the models.
        evals: the setups every model is evaluated on.
        eval_episodes: rollouts per model and setup (unless the setup gives its own).
        eval_seed: first rollout seed (episodes ``eval_seed, eval_seed + 1, ...``; disjoint
            from the collection seeds 0, 1, ... and the periodic evaluation's 10 000, ...).
        keep_seeds: evaluate only the best ``keep_seeds`` seeds of each (task, policy, K)
            by their best periodic evaluation, as the thesis's "3 best of 5" (``None``: all).
        train: optimisation settings.
        backend: PoseTracker backend of collection and evaluation.
        pose_limits: how far the pose policies' targets may reach per control step in
            evaluation (:data:`~kinbi.ik.targets.POSE_LIMITS`; the thesis's, by default).
    """

    study: str
    preset: str
    description: str
    collect: dict[str, int]
    cells: tuple[Cell, ...]
    evals: tuple[EvalSetup, ...]
    eval_episodes: int
    eval_seed: int = 100_000
    keep_seeds: int | None = None
    train: TrainSettings = field(default_factory=TrainSettings)
    backend: str = "osc"
    pose_limits: str = "thesis"

    def __post_init__(self) -> None:
        for cell in self.cells:
            if self.collect.get(cell.task, 0) < cell.demos:
                raise ConfigError(f"{self.study}/{self.preset}: {cell.task} trains on "
                                  f"{cell.demos} demos but collects {self.collect.get(cell.task)}")
        if self.eval_episodes < 1 or not self.evals or \
                any(e.episodes is not None and e.episodes < 1 for e in self.evals):
            raise ConfigError("a plan needs at least one evaluation setup and episode")
        names = [(c.task, c.name, c.demos, c.seed) for c in self.cells]
        if len(set(names)) != len(names):
            raise ConfigError(f"{self.study}/{self.preset}: two cells of one name")
        if self.keep_seeds is not None and self.train.periodic_eval_episodes <= 0:
            raise ConfigError("keep_seeds selects seeds by their periodic evaluation; set "
                              "periodic_eval_episodes > 0")

    def seed_groups(self) -> dict[tuple, list[Cell]]:
        """Its cells by (task, policy name, K): the seeds of one model, among which
        ``keep_seeds`` chooses."""
        groups: dict[tuple, list[Cell]] = {}
        for cell in self.cells:
            groups.setdefault((cell.task, cell.name, cell.demos), []).append(cell)
        return groups

    def step_count(self) -> int:
        """Its steps: the collections, the models and the evaluations of the cells it
        evaluates (with ``keep_seeds``: that many seeds of each (task, policy, K))."""
        evaluated = len(self.cells) if self.keep_seeds is None else \
            sum(min(self.keep_seeds, len(g)) for g in self.seed_groups().values())
        return len(self.collect) + len(self.cells) + evaluated * len(self.evals)

    def limits(self, cell: Cell) -> str:
        """The pose limits ``cell`` is evaluated with (vector policies: ``none``, their delta
        actions are limited either way)."""
        from kinbi.learn.policies.registry import data_form

        if data_form(cell.policy).name != "pose":
            return "none"
        return cell.pose_limits or self.pose_limits

    def subset(self, tasks: tuple[str, ...] = (), policies: tuple[str, ...] = (),
               seeds: tuple[int, ...] = ()) -> Plan:
        """This plan restricted to ``tasks``, ``policies`` and training ``seeds`` (empty: all
        of them); the cells keep their settings, so their cache keys, and results, are the
        full plan's. A plan that keeps its best seeds (``keep_seeds``) refuses a seed subset,
        which would change the seeds it chooses among."""
        choices: tuple[tuple[str, tuple, set], ...] = (  # names (str) or seeds (int)
            ("task", tasks, {c.task for c in self.cells}),
            ("policy", policies, {c.policy for c in self.cells}),
            ("seed", seeds, {c.seed for c in self.cells}))
        for kind, wanted, have in choices:
            unknown = sorted(set(wanted) - have)
            if unknown:
                raise ConfigError(f"{self.study} ({self.preset}) has no {kind} "
                                  f"{', '.join(map(repr, unknown))}; it has: "
                                  f"{', '.join(map(str, sorted(have)))}")
        if seeds and self.keep_seeds is not None:
            raise ConfigError(f"{self.study} ({self.preset}) evaluates the best "
                              f"{self.keep_seeds} seeds of each model; a subset of its seeds "
                              "would change which (run all of them)")
        if not tasks and not policies and not seeds:
            return self
        cells = tuple(c for c in self.cells if (not tasks or c.task in tasks)
                      and (not policies or c.policy in policies)
                      and (not seeds or c.seed in seeds))
        only = " and ".join(f"{k} {', '.join(map(str, v))}" for k, v in (
            ("tasks", tasks), ("policies", policies), ("seeds", seeds)) if v)
        return replace(self, cells=cells, description=f"{self.description}; only {only}",
                       collect={t: n for t, n in self.collect.items()
                                if t in {c.task for c in cells}})

    def to_json(self) -> dict:
        d = asdict(self)
        d["cells"] = len(self.cells)
        d["tasks"] = sorted({c.task for c in self.cells})
        d["policies"] = sorted({c.policy for c in self.cells})
        d["demos"] = sorted({c.demos for c in self.cells})
        d["seeds"] = sorted({c.seed for c in self.cells})
        return d
