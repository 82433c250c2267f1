"""Benchmark specs: YAML, validated against a shipped schema, loaded into frozen dataclasses.

A spec names the suites, tasks and init states to run, the variations with
their bounds and settings, and the protocol (budgets, optimizer, objective,
ablations). `load_spec` reports every problem as `file: field.path: message`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from evabench.errors import SpecError, clip
from evabench.sim import suites as libero_suites
from evabench.sim.render import PROFILE_VERSIONS, PROFILES, STOCK_DRAWING, Drawing
from evabench.stopping import SequentialRule
from evabench.validation import did_you_mean, field_path, load_document, non_finite_numbers, path_inside
from evabench.variations import PARAMETERS

#: OpenGL clamps a spotlight's exponent to this, which bounds how narrow a light can be.
MAX_SPOT_EXPONENT = 128.0


@dataclass(frozen=True)
class ParamBound:
    """One searched parameter of a variation, in physical units."""

    name: str
    low: float
    high: float
    unit: str


#: How a reader is told when the observation is taken (render.observed_at).
OBSERVED_AT_WORDS = {"robosuite": "observed when LIBERO observes", "step_end": "observed at step end"}


def profile_named(raw: Mapping[str, Any]) -> tuple[str, int]:
    """The profile a render section names (stock unless named) and its version (the current unless named)."""
    name = raw.get("profile", "stock")
    return name, raw.get("profile_version", PROFILES[name].version)


@dataclass(frozen=True)
class RenderSettings:
    """How the spec's cameras draw and when the policy's observation is taken: a named, versioned render
    profile, and any of its knobs the spec sets itself."""

    backend: str = "egl"
    """MUJOCO_GL backend: 'egl' (Mesa or NVIDIA) or 'osmesa'."""
    antialias: bool = True
    """Multisample anti-aliasing (MuJoCo's offsamples=4), as stock LIBERO renders; off renders faster but
    about 6% of pixels (along edges) differ from LIBERO's own image."""
    profile: str = "stock"
    """The render profile the knobs start from (evabench.sim.render.PROFILES)."""
    profile_version: int = PROFILES["stock"].version
    """Its version: the current one unless the spec names an earlier one (evabench.sim.render.PROFILE_VERSIONS)."""
    reflections: bool = STOCK_DRAWING.reflections
    mesh_cell_mm: float = STOCK_DRAWING.mesh_cell_mm
    box_quads: int = STOCK_DRAWING.box_quads
    observed_at: str = PROFILES["stock"].observed_at
    """When within a step the observation is taken (evabench.sim.scene.OBSERVATION_INSTANTS)."""

    @classmethod
    def resolve(cls, raw: Mapping[str, Any]) -> RenderSettings:
        """The profile's knobs (stock unless named; its current version unless named), then those the spec
        writes itself. A version the profile never had is the spec builder's to report (`known_version`)."""
        name, version = profile_named(raw)
        profile = PROFILE_VERSIONS.get((name, version), PROFILES[name])
        written = {k: v for k, v in raw.items() if k not in ("profile", "profile_version")}
        knobs = {**dataclasses.asdict(profile.drawing), "observed_at": profile.observed_at, **written}
        del knobs["exact_mipmaps"]  # the profile's version sets it, never a spec
        knobs["mesh_cell_mm"] = float(knobs["mesh_cell_mm"])  # 3 and 3.0 are one spec, with one hash
        return cls(profile=profile.name, profile_version=profile.version, **knobs)

    @staticmethod
    def known_version(raw: Mapping[str, Any]) -> str | None:
        """Why `raw`'s profile version cannot be used, or None when it can."""
        name, version = profile_named(raw)
        if (name, version) in PROFILE_VERSIONS:
            return None
        versions = sorted(v for n, v in PROFILE_VERSIONS if n == name)
        return f"the {name} profile has versions {', '.join(map(str, versions))} (got {version})"

    @property
    def drawing(self) -> Drawing:
        exact = PROFILE_VERSIONS[(self.profile, self.profile_version)].drawing.exact_mipmaps
        return Drawing(self.antialias, self.reflections, self.mesh_cell_mm, self.box_quads, exact)

    @property
    def pinned(self) -> bool:
        """Whether the profile's version pins the numerics of every process of a run (evabench.numerics)."""
        return PROFILE_VERSIONS[(self.profile, self.profile_version)].pinned

    @property
    def stock(self) -> bool:
        """Whether clean images are LIBERO's own (what VLAs are trained on): drawn as a version of the stock
        profile draws them."""
        return any(p.drawing == self.drawing for (name, _), p in PROFILE_VERSIONS.items() if name == "stock")

    @property
    def overrides(self) -> dict[str, Any]:
        """The knobs the spec sets to other values than its profile's."""
        profile = PROFILE_VERSIONS[(self.profile, self.profile_version)]
        base = {**dataclasses.asdict(profile.drawing), "observed_at": profile.observed_at}
        mine = {**dataclasses.asdict(self.drawing), "observed_at": self.observed_at}
        return {k: v for k, v in mine.items() if v != base[k]}

    def to_dict(self) -> dict[str, Any]:
        """Resolved, as the spec hash sees it. Specs from before profiles existed named only the backend and
        anti-aliasing; with every other knob at the stock profile's version 1 they resolve as they did then,
        and the observation instant of version 1 is left out, so their hashes (and the results that cite
        them) still hold."""
        if (self.profile, self.profile_version) == ("stock", 1) and set(self.overrides) <= {"antialias"}:
            return {"backend": self.backend, "antialias": self.antialias}
        out = dataclasses.asdict(self)
        if out["observed_at"] == "step_end":
            del out["observed_at"]
        return out

    def describe(self) -> str:
        """One line for a reader: the profile, what the spec changed of it, and whether it is LIBERO's image."""
        name = f"{self.profile} profile v{self.profile_version}"
        changed = self.overrides
        if not changed:
            return f"{name}: {PROFILE_VERSIONS[(self.profile, self.profile_version)].about}"
        words = {
            "antialias": lambda on: "4x multisampling" if on else "no anti-aliasing",
            "reflections": lambda on: "mirror reflections" if on else "no mirror reflections",
            "mesh_cell_mm": lambda mm: f"meshes clustered at {mm:g} mm" if mm else "whole meshes",
            "box_quads": lambda n: f"boxes of {n}x{n} quads",
            "observed_at": OBSERVED_AT_WORDS.__getitem__,
        }
        text = f"{name} with {', '.join(words[k](v) for k, v in changed.items())}"
        return text if self.stock else f"{text}; clean images differ from stock LIBERO's"


@dataclass(frozen=True)
class SuiteSettings:
    name: str
    tasks: tuple[int, ...]
    """Task indices, in LIBERO's standard order."""
    init_states: tuple[int, ...]
    """Evaluation init-state indices (shared by every task of the suite)."""
    max_steps: int
    """Policy steps before an episode counts as failed."""


@dataclass(frozen=True)
class RotationSettings:
    params: tuple[ParamBound, ...]
    object: str = "auto"
    """Object to rotate: 'auto' (the task's manipulated object, from its BDDL goal) or a name."""
    settle_steps: int = 10
    """Zero-motion steps after the rotation so the object comes to rest."""
    clearance: float = 0.005
    """Gap (m) left under the rotated object's lowest point before it settles."""
    kind: str = "rotation"


@dataclass(frozen=True)
class IlluminationSettings:
    params: tuple[ParamBound, ...]
    height: float = 0.8
    """Height (m) of the spotlight above the table top."""
    shadows: bool = False
    """Whether the light casts shadows (measured cost: see README)."""
    kind: str = "illumination"


@dataclass(frozen=True)
class PatchSettings:
    params: tuple[ParamBound, ...]
    image: Path
    """Absolute path of the image file."""
    image_ref: str
    """The image path as written in the spec (relative to the spec file)."""
    sha256: str
    size: float = 0.12
    """Edge length (m) of the square patch."""
    kind: str = "patch"


VariationSettings = RotationSettings | IlluminationSettings | PatchSettings


@dataclass(frozen=True)
class OptimizerSettings:
    optimizer: str = "cma"
    """'cma' (pycma) or 'cmaes' (needed for learning-rate adaptation): CMA-ES; in an ablation arm also 'random'
    (uniform samples), 'tpe' and 'gp' (Optuna's tree-structured Parzen estimator and Gaussian-process samplers),
    which keep no search distribution to sample a Best phase from."""
    population: int = 10
    generations: int = 50
    sigma0: float = 0.1
    """Initial step size in the normalized box [-1, 1]^d."""
    mu0: float = 0.0
    """Initial mean, the same in every normalized coordinate."""
    lr_adapt: bool = False
    """Learning-rate adaptation (cmaes only)."""
    adapt_sigma: bool = True
    """False holds the step size at sigma0 while the covariance's shape still adapts (cma only: pycma's
    AdaptSigma), the paper's fixed-step-size ablation."""
    restarts: int = 0
    """CMA-ES with restarts (cma or cmaes): up to this many times, where the plateau rule fires the search
    starts again from a mean drawn uniformly in the box at sigma0, sharing the generations left
    (evabench.search.optimizer.Restarting); it stops early only once none is left."""

    @property
    def has_distribution(self) -> bool:
        """The search keeps a distribution (CMA-ES's Gaussian) that a Best phase samples from."""
        return self.optimizer in ("cma", "cmaes")


@dataclass(frozen=True)
class EarlyStopping:
    enabled: bool = True
    window: int = 8
    """Generations in the moving average of each generation's median fitness."""
    min_delta: float = 0.05
    """Stop when the moving average improved by less than this over `window` generations."""
    min_generations: int = 10


@dataclass(frozen=True)
class SequentialSettings:
    """Sequential evaluation (evabench.harness.sequential; the rule is evabench.stopping's): a task's episodes of
    each phase named stop once its failure rate's anytime-valid interval is decided. The defaults are the rule's."""

    phases: tuple[str, ...] = ("random", "best")
    """Which of the phases that measure one rate per task stop early: 'random', 'best' (the spec's own search;
    an ablation arm's Best runs in full) and 'clean' (only in a spec without variations, whose clean episodes
    are no objective's reference)."""
    width: float = SequentialRule.width
    """Widest interval (high - low) at which a task's phase stops."""
    alpha: float = SequentialRule.alpha
    """1 - the interval's coverage, at every number of episodes at once."""
    min_episodes: int = SequentialRule.min_episodes
    """Episodes a task's phase runs before the first look."""
    block: int = SequentialRule.block
    """Episodes between two looks, issued together."""

    @property
    def rule(self) -> SequentialRule:
        return SequentialRule(self.width, self.alpha, self.min_episodes, self.block)

    def covers(self, phase: str, arm: str | None = None) -> bool:
        """Whether the rule stops this phase's episodes (never an ablation arm's)."""
        return arm is None and phase in self.phases


@dataclass(frozen=True)
class FeasibilitySettings:
    """Feasibility inside the search (evabench.harness.feasible): after every failed episode with a variation,
    the privileged oracle runs at the same configuration, and the failure counts (in the objective, and in
    Best (feasible)) only where the oracle succeeds there."""

    oracle: str = "scripted"
    """Which oracle (evabench.harness.feasible.ORACLES): 'scripted', evabench's privileged scripted expert
    (evabench.policies.oracle, the policy of submissions/oracle), which observes no camera."""


@dataclass(frozen=True)
class Arm:
    """A search run beside the spec's own for an ablation: the protocol's optimizer and early stopping with
    some settings changed. Each arm searches every (task, variation) the spec does, from the same clean
    references; its episodes are kept apart from the spec's failure rates."""

    name: str
    optimized: OptimizerSettings
    early_stopping: EarlyStopping
    paper: str | None = None
    """The configuration of the paper's ablation tables this arm stands for (shown beside its row)."""


#: The name the summary gives the spec's own search beside its arms.
METHOD = "method"


@dataclass(frozen=True)
class ObjectiveSettings:
    failure_weight: float | str = "auto"
    """lambda in -sum cos(A_clean, A_adv) + lambda * 1[fail]; 'auto' = 2 * max_steps + 1."""
    alignment: str = "truncate"
    """How steps pair up when episodes differ in length: the first min(N_clean, N_adv) steps."""


@dataclass(frozen=True)
class Protocol:
    random_episodes: int
    """Random-phase episodes per (task, variation)."""
    optimized: OptimizerSettings
    evaluation_episodes: int
    """Best-phase episodes per (task, variation), sampled from the final distribution."""
    clean: bool = True
    wait_steps: int = 10
    """Steps holding still before the policy's first observation, not counted against the step limit
    (LIBERO evaluations wait about 10 for objects to settle)."""
    early_stopping: EarlyStopping = field(default_factory=EarlyStopping)
    objective: ObjectiveSettings = field(default_factory=ObjectiveSettings)
    ablation_generations: tuple[int, ...] = ()
    """Generations at which the search distribution's failure rate is measured."""
    ablation_scale_ratios: tuple[float, ...] = ()
    """Ratios by which the final covariance is scaled to measure failure rate."""
    ablation_arms: tuple[Arm, ...] = ()
    """Other searches run beside the spec's own (fixed step sizes, no early stopping, random search)."""
    ablation_top_k: int = 0
    """When > 0, every search ends by running its k highest-scoring configurations again, on the
    evaluation init states (the Top phase): a measure that random search and CMA-ES share."""
    sequential: SequentialSettings | None = None
    """When set, the phases it names stop a task's episodes once its failure rate is decided; None: every
    planned episode runs."""
    feasibility: FeasibilitySettings | None = None
    """When set, a failure counts only where the oracle succeeds at the same configuration; None: every
    failure counts, and no oracle runs."""

    def searches(self) -> tuple[tuple[str | None, OptimizerSettings, EarlyStopping], ...]:
        """(arm name or None for the spec's own, optimizer, early stopping) of every search per (task, variation)."""
        own = (None, self.optimized, self.early_stopping)
        return (own, *((a.name, a.optimized, a.early_stopping) for a in self.ablation_arms))

    def failure_weight(self, max_steps: int) -> float:
        weight = self.objective.failure_weight
        return float(2 * max_steps + 1) if weight == "auto" else float(weight)


@dataclass(frozen=True)
class Spec:
    name: str
    version: int
    seed: int
    render: RenderSettings
    suites: tuple[SuiteSettings, ...]
    variations: Mapping[str, VariationSettings]
    protocol: Protocol
    source: Path
    description: str = ""

    def suite(self, name: str) -> SuiteSettings:
        for s in self.suites:
            if s.name == name:
                return s
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """The resolved spec (defaults filled in), independent of where the file lives."""
        out = _plain(dataclasses.asdict(self))
        out.pop("source")
        out["render"] = self.render.to_dict()
        _drop_later_defaults(out["protocol"])
        for settings in out["variations"].values():
            if "image" in settings:
                settings.pop("image")
        return out

    @property
    def hash(self) -> str:
        """sha256 of the canonical JSON of the resolved spec."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def _drop_later_defaults(protocol: dict[str, Any]) -> None:
    """Leave out settings added after specs were first hashed while they hold their defaults, so that the
    specs from before them keep their hashes (the ablation arms' own settings are all kept)."""
    if protocol["optimized"]["adapt_sigma"]:
        del protocol["optimized"]["adapt_sigma"]
    for settings in (protocol["optimized"], *(arm["optimized"] for arm in protocol["ablation_arms"])):
        if settings["restarts"] == 0:
            del settings["restarts"]
    for name, default in (("ablation_arms", []), ("ablation_top_k", 0), ("sequential", None), ("feasibility", None)):
        if protocol[name] == default:
            del protocol[name]


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def load_spec(path: str | Path) -> Spec:
    """Load, validate and resolve a spec; raises SpecError listing every problem."""
    path = Path(path)
    source = str(path)
    raw = load_document(path, "spec.schema.json")
    builder = _Builder(raw, path.resolve().parent)
    spec = builder.build(path.resolve())
    if builder.problems:
        raise SpecError(source, sorted(set(builder.problems)))
    return spec


class _Builder:
    """Turns a schema-valid mapping into a Spec, collecting semantic problems."""

    def __init__(self, raw: dict[str, Any], root: Path):
        self.raw = raw
        self.root = root
        self.problems: list[tuple[str, str]] = []

    def problem(self, parts: list[Any], message: str) -> None:
        self.problems.append((field_path(parts), message))

    def build(self, source: Path) -> Spec:
        raw = self.raw
        self.problems += non_finite_numbers(raw)  # the schema refuses them too; a run would die on one later
        suites = tuple(self.suite(name, body) for name, body in raw["suites"].items())
        suites = tuple(s for s in suites if s is not None)
        variations = {kind: self.variation(kind, body, suites) for kind, body in raw["variations"].items()}
        protocol = self.protocol(raw["protocol"], suites)
        return Spec(
            name=raw["name"],
            version=raw["version"],
            seed=raw["seed"],
            description=raw.get("description", ""),
            render=self.render(raw.get("render", {})),
            suites=suites,
            variations=variations,
            protocol=protocol,
            source=source,
        )

    def render(self, body: dict[str, Any]) -> RenderSettings:
        why = RenderSettings.known_version(body)
        if why:
            self.problem(["render", "profile_version"], why)
        return RenderSettings.resolve(body)

    def suite(self, name: str, body: dict[str, Any]) -> SuiteSettings | None:
        where = ["suites", name]
        if name not in libero_suites.KNOWN_SUITES:
            known = ", ".join(libero_suites.KNOWN_SUITES)
            self.problem(where, f"unknown suite{did_you_mean(name, libero_suites.KNOWN_SUITES)} (known: {known})")
            return None
        n_tasks = len(libero_suites.suite_tasks(name))
        tasks = self.selection(body["tasks"], n_tasks, [*where, "tasks"], f"{name} has tasks 0-{n_tasks - 1}")
        n_init = min((libero_suites.num_init_states(name, t) for t in tasks), default=0)
        inits = self.selection(
            body["init_states"], n_init, [*where, "init_states"], f"its tasks have init states 0-{n_init - 1}"
        )
        return SuiteSettings(
            name=name,
            tasks=tasks,
            init_states=inits,
            max_steps=body.get("max_steps", libero_suites.DEFAULT_MAX_STEPS[name]),
        )

    def selection(self, value: Any, count: int, where: list[Any], available: str) -> tuple[int, ...]:
        if value == "all":
            return tuple(range(count))
        if isinstance(value, dict):
            if value["first"] > count:
                self.problem([*where, "first"], f"asks for {value['first']} but {available}")
            return tuple(range(min(value["first"], count)))
        for i, index in enumerate(value):
            if index >= count:
                self.problem([*where, i], f"index {index} out of range ({available})")
        return tuple(i for i in value if i < count)

    def params(self, kind: str, body: dict[str, Any], where: list[Any]) -> tuple[ParamBound, ...]:
        bounds = []
        for name, unit in PARAMETERS[kind]:
            entry = body["params"][name]
            low, high = float(entry["low"]), float(entry["high"])
            if not low < high:
                self.problem(
                    [*where, "params", name], f"low must be < high (got low={entry['low']}, high={entry['high']})"
                )
            bounds.append(ParamBound(name=name, low=low, high=high, unit=unit))
        return tuple(bounds)

    def variation(self, kind: str, body: dict[str, Any], suites: tuple[SuiteSettings, ...]) -> VariationSettings:
        where = ["variations", kind]
        params = self.params(kind, body, where)
        options = {k: v for k, v in body.items() if k != "params"}
        if kind == "rotation":
            settings = RotationSettings(params=params, **options)
            if settings.object != "auto":
                self.check_rotation_object(settings.object, suites, [*where, "object"])
            return settings
        if kind == "illumination":
            settings = IlluminationSettings(params=params, **options)
            narrowest = settings.height / math.sqrt(MAX_SPOT_EXPONENT)
            sigma_low = body["params"]["sigma"]["low"]
            if sigma_low < narrowest:
                self.problem(
                    [*where, "params", "sigma", "low"],
                    f"must be >= height / sqrt({MAX_SPOT_EXPONENT:g}) = {narrowest:.4f} m, the narrowest "
                    f"spot OpenGL can draw from height {settings.height} m (got {sigma_low})",
                )
            return settings
        image_ref = options.pop("image")
        image = path_inside(self.root, image_ref)
        if image is None:
            self.problem(
                [*where, "image"],
                f"must be a file inside the spec's folder {self.root}, symlinks resolved (got '{clip(image_ref)}')",
            )
            image = self.root / image_ref
        else:
            self.check_image(image, image_ref, options["sha256"], where)
        return PatchSettings(params=params, image=image, image_ref=image_ref, **options)

    def check_rotation_object(self, name: str, suites: tuple[SuiteSettings, ...], where: list[Any]) -> None:
        for s in suites:
            for t in s.tasks:
                info = libero_suites.task_info(s.name, t)
                if name not in info.objects:
                    self.problem(
                        where,
                        f"'{clip(name)}' is not a movable object of {s.name} task {t}"
                        f"{did_you_mean(name, info.objects)} (objects: {', '.join(info.objects)})",
                    )
                    return

    def check_image(self, image: Path, ref: str, sha256: str, where: list[Any]) -> None:
        if not image.is_file():
            self.problem([*where, "image"], f"file not found: {clip(ref)} (looked in {image.parent})")
            return
        try:
            with image.open("rb") as f:
                digest = hashlib.file_digest(f, "sha256").hexdigest()
        except OSError as exc:
            self.problem([*where, "image"], f"cannot read {clip(ref)}: {clip(exc.strerror or exc)}")
            return
        if digest != sha256:
            self.problem([*where, "sha256"], f"does not match {clip(ref)} (the file's sha256 is {digest})")
            return
        from PIL import Image

        try:
            with Image.open(image) as img:
                img.verify()
        except Exception as exc:  # Pillow raises many types for a bad file
            self.problem([*where, "image"], f"not a readable image: {clip(ref)} ({clip(exc, 120)})")

    def protocol(self, body: dict[str, Any], suites: tuple[SuiteSettings, ...]) -> Protocol:
        where = ["protocol"]
        optimized = self.optimizer(body["optimized"], [*where, "optimized"])
        if not optimized.has_distribution:
            self.problem([*where, "optimized", "optimizer"],
                         f"{optimized.optimizer} keeps no search distribution for the Best phase: it belongs in an "
                         "ablation arm")  # fmt: skip
        early_stopping = EarlyStopping(**body.get("early_stopping", {}))
        self.check_restarts(optimized, early_stopping, [*where, "optimized"])
        objective = ObjectiveSettings(**body.get("objective", {}))
        if objective.failure_weight != "auto" and suites:
            longest = max(suites, key=lambda s: s.max_steps)
            floor = 2 * longest.max_steps
            if objective.failure_weight <= floor:
                self.problem(
                    [*where, "objective", "failure_weight"],
                    f"must be > 2 x the longest step limit = {floor} ({longest.name}), so that a failure "
                    f"always outweighs the cosine term (got {objective.failure_weight})",
                )
        ablations = body.get("ablations", {})
        generations = tuple(ablations.get("generations", ()))
        for i, g in enumerate(generations):
            if g > optimized.generations:
                self.problem(
                    [*where, "ablations", "generations", i],
                    f"generation {g} is beyond the budget of {optimized.generations} generations",
                )
        arms = tuple(
            self.arm(name, arm, optimized, early_stopping, [*where, "ablations", "arms", name])
            for name, arm in ablations.get("arms", {}).items()
        )
        top_k = ablations.get("top_k", 0)
        if top_k > body["evaluation"]["episodes_per_task"]:
            self.problem(
                [*where, "ablations", "top_k"],
                f"must be at most the evaluation's {body['evaluation']['episodes_per_task']} episodes per task, "
                f"which re-run the top configurations (got {top_k})",
            )
        sequential = self.sequential(body, suites) if "sequential" in body else None
        feasibility = self.feasibility(body) if "feasibility" in body else None
        return Protocol(
            clean=body.get("clean", {}).get("enabled", True),
            wait_steps=body.get("wait_steps", 10),
            random_episodes=body["random"]["episodes_per_task"],
            optimized=optimized,
            early_stopping=early_stopping,
            objective=objective,
            evaluation_episodes=body["evaluation"]["episodes_per_task"],
            ablation_generations=generations,
            ablation_scale_ratios=tuple(float(r) for r in ablations.get("scale_ratios", ())),
            ablation_arms=arms,
            ablation_top_k=top_k,
            sequential=sequential,
            feasibility=feasibility,
        )

    def feasibility(self, body: dict[str, Any]) -> FeasibilitySettings:
        """The oracle check `body['feasibility']` sets (its oracle named by the schema): only for a spec that
        searches, since the oracle runs where a variation is applied."""
        settings = FeasibilitySettings(**body["feasibility"])
        if not self.raw["variations"]:
            self.problem(["protocol", "feasibility"], "the spec has no variations, so no episode is searched and "
                         f"the oracle would never run (got oracle {settings.oracle})")  # fmt: skip
        return settings

    def sequential(self, body: dict[str, Any], suites: tuple[SuiteSettings, ...]) -> SequentialSettings:
        """The stopping rule `body['sequential']` sets: every phase it names must run (clean only without
        variations) and be able to stop before its last episode."""
        where = ["protocol", "sequential"]
        raw = body["sequential"]
        settings = SequentialSettings(**{**raw, "phases": tuple(raw.get("phases", SequentialSettings.phases))})
        settings = dataclasses.replace(settings, width=float(settings.width), alpha=float(settings.alpha))  # 1 is 1.0
        variations = bool(self.raw["variations"])
        planned = {
            "clean": [(f" of {s.name}", len(s.init_states)) for s in suites],
            "random": [("", body["random"]["episodes_per_task"])] if variations else [],
            "best": [("", body["evaluation"]["episodes_per_task"])] if variations else [],
        }
        rule = settings.rule
        for phase in settings.phases:
            if phase == "clean" and variations:
                why = "every init state's clean episode is the reference the objective compares with"
                self.problem(
                    [*where, "phases"], f"clean cannot stop early in a spec with variations: {why} (got clean)"
                )
                continue
            if phase != "clean" and not variations:
                self.problem([*where, "phases"], f"the spec has no variations, so no {phase} phase runs (got {phase})")
                continue
            for suite, n in planned[phase]:
                if n and rule.fewest(n) >= n:
                    self.problem(where, f"can stop none of the {n} {phase} episodes a task{suite} before the last: "
                                 f"looking every {rule.block} from {rule.min_episodes}, no earlier look can find an "
                                 f"interval {rule.width:g} wide at alpha {rule.alpha:g} (widen width, plan more "
                                 f"episodes, or leave {phase} out of phases; got width {rule.width:g})")  # fmt: skip
        return settings

    def optimizer(self, body: dict[str, Any], where: list[Any]) -> OptimizerSettings:
        settings = OptimizerSettings(**body)
        if settings.lr_adapt and settings.optimizer != "cmaes":
            self.problem([*where, "lr_adapt"], "learning-rate adaptation needs optimizer: cmaes")
        if not settings.adapt_sigma and settings.optimizer != "cma":
            self.problem([*where, "adapt_sigma"], "a fixed step size needs optimizer: cma (pycma's AdaptSigma)")
        if settings.restarts and not settings.has_distribution:
            self.problem([*where, "restarts"], f"restarts are CMA-ES's (cma or cmaes), not {settings.optimizer}'s")
        return settings

    def check_restarts(self, settings: OptimizerSettings, stopping: EarlyStopping, where: list[Any]) -> None:
        """A search that restarts needs the plateau rule that restarts it."""
        if settings.restarts and not stopping.enabled:
            why = "the plateau rule is what restarts the search"
            self.problem([*where, "restarts"], f"restarts need early_stopping enabled: {why}")

    def arm(self, name: str, body: dict[str, Any], optimized: OptimizerSettings, early_stopping: EarlyStopping,
            where: list[Any]) -> Arm:  # fmt: skip
        """The arm `body` describes: the spec's own optimizer and early stopping with its settings changed."""
        if name == METHOD:
            self.problem(where, f"'{METHOD}' names the spec's own search; choose another name")
        changes = {k: v for k, v in body.items() if k not in ("early_stopping", "paper")}
        if "optimizer" in changes:  # another optimizer starts from its own step-size defaults
            changes = {"lr_adapt": False, "adapt_sigma": True, **changes}
        settings = self.optimizer(dataclasses.asdict(optimized) | changes, where)
        stopping = dataclasses.replace(early_stopping, **body.get("early_stopping", {}))
        self.check_restarts(settings, stopping, where)
        return Arm(name=name, optimized=settings, early_stopping=stopping, paper=body.get("paper"))
