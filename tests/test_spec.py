import math
import subprocess
import sys

import pytest
import yaml

from evabench.errors import SpecError
from evabench.spec import load_spec
from tests.helpers import SMOKE, SPECS, STANDARD


def problems(path):
    """The error lines for a bad spec, with its folder left out for brevity."""
    with pytest.raises(SpecError) as info:
        load_spec(path)
    return [line.replace(f"{path.parent}/", "") for line in info.value.lines()]


def one_problem(spec_writer, edit):
    lines = problems(spec_writer(edit))
    assert len(lines) == 1, lines
    return lines[0]


def test_standard_spec_is_the_paper_protocol():
    spec = load_spec(STANDARD)
    assert [s.name for s in spec.suites] == ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    assert [s.max_steps for s in spec.suites] == [220, 280, 300, 520]
    for s in spec.suites:
        assert s.tasks == tuple(range(10))
        assert s.init_states == tuple(range(50))
    opt = spec.protocol.optimized
    assert (opt.population, opt.generations, opt.sigma0, opt.mu0) == (10, 50, 0.1, 0.0)
    assert spec.protocol.evaluation_episodes == 50
    assert set(spec.variations) == {"rotation", "illumination", "patch"}


def test_smoke_spec_is_small(smoke_spec):
    assert sum(len(s.tasks) * len(s.init_states) for s in smoke_spec.suites) <= 8
    assert all(s.max_steps <= 150 for s in smoke_spec.suites)
    assert smoke_spec.protocol.optimized.population * smoke_spec.protocol.optimized.generations <= 20


def test_lite_specs_keep_to_init_states_the_demonstrations_never_used():
    from evabench.harness.run import Campaign, Selection
    from evabench.sim.suites import DEFAULT_MAX_STEPS

    demo_inits = set(range(10, 40))  # scripts/train_visuomotor.sh: DEMO_INITS=10-39
    lite = load_spec(SPECS / "eva-libero-lite.yaml")
    clean = load_spec(SPECS / "eva-libero-lite-clean.yaml")
    for spec in (lite, clean):
        (suite,) = spec.suites
        assert suite.name == "libero_object" and suite.tasks == tuple(range(10))
        assert not demo_inits & set(suite.init_states)
    # the clean spec keeps LIBERO's own step limit; the lite protocol trims it to keep a run under three hours
    assert clean.suite("libero_object").max_steps == 280
    assert lite.suite("libero_object").max_steps == 200
    assert set(lite.variations) == {"rotation", "illumination", "patch"}
    # a spec without variations runs the clean phase alone
    assert clean.variations == {}
    assert Campaign(clean, Selection()).upper_bound() == 10 * 20
    # the four-suite spec: every task of the four suites, each from init states no demonstration used
    four = load_spec(SPECS / "eva-libero-lite-4suites.yaml")
    assert [s.name for s in four.suites] == ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    for suite in four.suites:
        assert suite.tasks == tuple(range(10)) and suite.init_states == tuple(range(10))
        assert suite.max_steps == DEFAULT_MAX_STEPS[suite.name]
    assert four.render.profile == "fast" and four.protocol == load_spec(SPECS / "eva-libero-lite-fast.yaml").protocol
    # its clean spec draws the same clean episodes, so it can be run first
    four_clean = load_spec(SPECS / "eva-libero-lite-4suites-clean.yaml")
    assert (four_clean.seed, four_clean.suites, four_clean.render) == (four.seed, four.suites, four.render)
    assert four_clean.protocol.wait_steps == four.protocol.wait_steps and four_clean.variations == {}
    assert Campaign(four_clean, Selection()).upper_bound() == 40 * 10


def test_defaults_are_filled_in(spec_writer):
    def drop_defaults(raw):
        del raw["suites"]["libero_spatial"]["max_steps"]
        del raw["variations"]["rotation"]["settle_steps"]
        del raw["protocol"]["objective"]

    spec = load_spec(spec_writer(drop_defaults))
    assert spec.suite("libero_spatial").max_steps == 220
    assert spec.variations["rotation"].settle_steps == 10
    assert spec.protocol.failure_weight(220) == 441


def test_hash_is_canonical_and_tracks_content(spec_writer, smoke_spec):
    reordered = spec_writer(lambda raw: raw.update(dict(reversed(list(raw.items())))), "reordered.yaml")
    assert load_spec(reordered).hash == smoke_spec.hash
    changed = spec_writer(lambda raw: raw.update(seed=raw["seed"] + 1), "changed.yaml")
    assert load_spec(changed).hash != smoke_spec.hash
    assert len(smoke_spec.hash) == 64


def test_negative_sigma_names_file_and_field(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["illumination"]["params"]["sigma"].update(low=-0.1))
    assert line == "smoke.yaml: variations.illumination.params.sigma.low: must be > 0 (got -0.1)"


def test_unknown_suite_lists_known_ones(spec_writer):
    def edit(raw):
        raw["suites"]["libero_spatail"] = raw["suites"].pop("libero_spatial")

    line = one_problem(spec_writer, edit)
    assert "suites.libero_spatail: unknown suite; did you mean 'libero_spatial'?" in line
    assert "known: libero_spatial, libero_object, libero_goal, libero_10" in line


def test_task_index_out_of_range(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["suites"]["libero_spatial"].update(tasks=[0, 12]))
    assert line == "smoke.yaml: suites.libero_spatial.tasks[1]: index 12 out of range (libero_spatial has tasks 0-9)"


def test_init_state_out_of_range(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["suites"]["libero_object"].update(init_states={"first": 60}))
    assert "suites.libero_object.init_states.first: asks for 60 but its tasks have init states 0-49" in line


def test_low_not_below_high(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["patch"]["params"]["x"].update(low=0.3, high=0.1))
    assert line == "smoke.yaml: variations.patch.params.x: low must be < high (got low=0.3, high=0.1)"


def test_unknown_key_suggests_the_right_one(spec_writer):
    def edit(raw):
        raw["variations"]["rotation"]["settle_step"] = raw["variations"]["rotation"].pop("settle_steps")

    line = one_problem(spec_writer, edit)
    assert line == "smoke.yaml: variations.rotation.settle_step: unknown key; did you mean 'settle_steps'?"


def test_unknown_variation_kind(spec_writer):
    line = one_problem(
        spec_writer, lambda raw: raw["variations"].update(lighting=raw["variations"].pop("illumination"))
    )
    assert "variations.lighting: unknown key" in line


def test_patch_image_missing(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["patch"].update(image="patches/nope.png"))
    assert "variations.patch.image: file not found: patches/nope.png" in line


def test_patch_image_wrong_sha256(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["patch"].update(sha256="0" * 64))
    assert "variations.patch.sha256: does not match patches/qr.png (the file's sha256 is 4094b892" in line


def test_sigma_below_what_a_spotlight_can_draw(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["illumination"]["params"]["sigma"].update(low=0.01))
    assert "variations.illumination.params.sigma.low: must be >= height / sqrt(128)" in line


def test_failure_weight_must_dominate_the_cosine_term(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["protocol"]["objective"].update(failure_weight=100))
    assert "protocol.objective.failure_weight: must be > 2 x the longest step limit = 300 (libero_object)" in line


def test_lr_adapt_needs_cmaes(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["protocol"]["optimized"].update(lr_adapt=True))
    assert "protocol.optimized.lr_adapt: learning-rate adaptation needs optimizer: cmaes" in line


def test_unknown_rotation_object(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["variations"]["rotation"].update(object="akita_black_bowl"))
    assert (
        "'akita_black_bowl' is not a movable object of libero_spatial task 0; did you mean 'akita_black_bowl_" in line
    )


def test_type_and_required_errors(spec_writer):
    def edit(raw):
        raw["seed"] = "abc"
        del raw["protocol"]["evaluation"]

    lines = problems(spec_writer(edit))
    assert "smoke.yaml: protocol.evaluation: is required" in lines
    assert "smoke.yaml: seed: must be an integer (got 'abc')" in lines


def test_yaml_is_loaded_safely(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("!!python/object/apply:os.system ['echo pwned']\n")
    (line,) = problems(path)
    assert line.startswith("evil.yaml: not valid YAML")


def test_cli_validate_exit_codes(spec_writer):
    bad = spec_writer(lambda raw: raw["variations"]["illumination"]["params"]["sigma"].update(low=-0.1))
    cmd = [sys.executable, "-m", "evabench.cli", "validate", str(SMOKE), str(STANDARD)]
    # the pilot's spec names the fast profile's version 1, which its cited run was drawn with
    fast = [str(SPECS / "eva-libero-lite-fast.yaml"), str(SPECS / "eva-libero-ablations-pilot.yaml")]
    ok = subprocess.run([*cmd, *fast], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.count("ok: ") == 4
    lines = ok.stdout.splitlines()
    # each says how it draws, observes and computes
    assert "stock profile v3 (observed when LIBERO observes; numerics pinned to x86-64-v3)" in lines[0]
    assert "fast profile v3 (observed when LIBERO observes; numerics pinned to x86-64-v3)" in lines[2]
    assert "fast profile v1 (observed at step end)" in lines[3]
    failed = subprocess.run([*cmd, str(bad)], capture_output=True, text=True)
    assert failed.returncode == 2
    assert "smoke.yaml: variations.illumination.params.sigma.low: must be > 0 (got -0.1)" in failed.stderr
    assert "Traceback" not in failed.stderr


@pytest.mark.parametrize(
    "field",
    [
        "variations.illumination.params.sigma.high",
        "variations.illumination.height",
        "variations.rotation.clearance",
        "variations.patch.size",
        "protocol.optimized.sigma0",
        "protocol.optimized.mu0",
        "protocol.early_stopping.min_delta",
        "protocol.objective.failure_weight",
        "protocol.ablations.scale_ratios[1]",
    ],
)
@pytest.mark.parametrize("bad", [math.inf, -math.inf, math.nan])
def test_every_number_must_be_finite(spec_writer, field, bad):
    def edit(raw):
        *parents, last = field.replace("[1]", ".1").split(".")
        target = raw
        for part in parents:
            target = target[part]
        target[int(last) if last.isdigit() else last] = bad

    expected = "must be a finite number"
    if field.endswith("failure_weight"):
        expected = "must be 'auto' or a finite number > 0"
    assert one_problem(spec_writer, edit) == f"smoke.yaml: {field}: {expected} (got {bad})"


def test_the_builder_refuses_non_finite_numbers_too(tmp_path):
    """Past the schema (a mapping built in code): the builder names every non-finite number."""
    from evabench.spec import _Builder

    raw = yaml.safe_load(SMOKE.read_text())
    raw["variations"]["illumination"]["params"]["sigma"]["high"] = math.inf
    raw["protocol"]["optimized"]["mu0"] = math.nan
    builder = _Builder(raw, SMOKE.parent)
    builder.build(SMOKE)
    assert ("variations.illumination.params.sigma.high", "must be a finite number (got inf)") in builder.problems
    assert ("protocol.optimized.mu0", "must be a finite number (got nan)") in builder.problems


def test_yaml_anchors_deep_nesting_and_duplicate_keys_are_refused_with_their_field(tmp_path):
    text = SMOKE.read_text()
    lines = text.splitlines()

    def line(start: str) -> int:
        return next(i for i, row in enumerate(lines, 1) if row.startswith(start))

    seed, population, clean = line("seed:"), line("    population:"), line("  clean:")
    cases = {
        "alias": (text.replace("seed: 20261214", "seed: &s 20261214\nversion_again: *s"),
                  f"alias.yaml: seed: YAML anchors and aliases (&, *) are not allowed (line {seed}, column 7)"),
        "deep": (text.replace("seed: 20261214", "seed: " + "[" * 1000 + "]" * 1000),
                 "deep.yaml: seed[0][0][0][0][0]...(23 more)[0][0][0]: nested deeper than 32 levels "
                 f"(line {seed}, column 38)"),
        "dup": (text.replace("    population: 4\n", "    population: 4\n    population: 40\n"),
                f"dup.yaml: protocol.optimized.population: duplicate key "
                f"(line {population + 1}; first at line {population})"),
        "intkey": (text.replace("  clean: {enabled: true}", "  clean: {enabled: true}\n  7: x"),
                   f"intkey.yaml: protocol.7: a key must be a string; quote it (line {clean + 1}, column 3)"),
        "bigint": (text.replace("seed: 20261214", "seed: " + "9" * 5000),
                   f"bigint.yaml: seed: an integer of 5000 digits is too long (line {seed}, column 7)"),
        "huge": (text + "#" * (1 << 20), "huge.yaml: larger than 256 KiB; a spec or submission is a few KiB"),
    }  # fmt: skip
    for name, (bad, expected) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(bad)
        assert problems(path) == [expected]


def test_patch_image_must_stay_inside_the_spec_folder(spec_writer, tmp_path):
    (tmp_path / "inside").mkdir()
    (tmp_path / "inside" / "link.png").symlink_to(SPECS / "patches" / "qr.png")
    for ref in ("../benchmark_specs/patches/qr.png", str(SPECS / "patches" / "qr.png"), "inside/link.png"):
        line = one_problem(spec_writer, lambda raw, ref=ref: raw["variations"]["patch"].update(image=ref))
        assert line == (
            f"smoke.yaml: variations.patch.image: must be a file inside the spec's folder {tmp_path.resolve()}, "
            f"symlinks resolved (got '{ref}')"
        )


def test_an_echoed_value_is_clipped(spec_writer):
    line = one_problem(spec_writer, lambda raw: raw["render"].update(backend="x" * 100_000))
    clipped = "x" * 57 + "... (100000 characters)"
    assert line == f"smoke.yaml: render.backend: must be one of egl, osmesa (got '{clipped}')"
    line = one_problem(spec_writer, lambda raw: raw["variations"]["rotation"].update(object="o" * 100_000))
    assert line == "smoke.yaml: variations.rotation.object: must be at most 100 characters (got 100000)"


def test_a_long_list_of_problems_is_cut_with_a_count(spec_writer):
    lines = problems(spec_writer(lambda raw: raw["suites"]["libero_spatial"].update(tasks=list(range(100)))))
    assert len(lines) == 21
    assert lines[-1] == "smoke.yaml: and 70 more problems"


def sequential(**rule):
    """An edit giving the smoke spec 20 Random and Best episodes a task and a sequential rule (`rule`'s settings)."""

    def edit(raw):
        raw["protocol"]["random"]["episodes_per_task"] = raw["protocol"]["evaluation"]["episodes_per_task"] = 20
        raw["protocol"]["sequential"] = rule

    return edit


def test_a_sequential_rule_is_filled_in_and_hashed_only_where_set(spec_writer):
    plain = load_spec(spec_writer(sequential(), "plain.yaml"))
    assert plain.protocol.sequential.phases == ("random", "best")
    assert (plain.protocol.sequential.width, plain.protocol.sequential.alpha) == (0.3, 0.05)
    assert plain.protocol.sequential.rule.fewest(20) == 15

    def without(raw):
        sequential()(raw)
        del raw["protocol"]["sequential"]

    unset = load_spec(spec_writer(without, "unset.yaml"))
    assert unset.protocol.sequential is None and "sequential" not in unset.to_dict()["protocol"]
    assert plain.hash != unset.hash
    assert plain.to_dict()["protocol"]["sequential"] == {"phases": ["random", "best"], "width": 0.3, "alpha": 0.05,
                                                         "min_episodes": 5, "block": 5}  # fmt: skip
    written = load_spec(spec_writer(sequential(phases=["random", "best"], width=0.3, min_episodes=5), "same.yaml"))
    assert written.hash == plain.hash  # the defaults written out are the same spec
    one = load_spec(spec_writer(sequential(width=1), "one.yaml"))
    assert one.hash == load_spec(spec_writer(sequential(width=1.0), "one-point-zero.yaml")).hash
    assert load_spec(spec_writer(sequential(block=3), "other.yaml")).hash != plain.hash


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ({"width": 0}, "protocol.sequential.width: must be > 0 (got 0)"),
        ({"alpha": 1}, "protocol.sequential.alpha: must be < 1 (got 1)"),
        ({"block": 0}, "protocol.sequential.block: must be >= 1 (got 0)"),
        ({"phases": ["top"]}, "protocol.sequential.phases[0]: must be one of clean, random, best (got 'top')"),
        ({"phases": []}, "protocol.sequential.phases: must have at least 1 item(s)"),
        ({"stop": True}, "protocol.sequential.stop: unknown key (allowed: phases, width, alpha, min_episodes, block)"),
        ({"phases": ["clean"]}, "protocol.sequential.phases: clean cannot stop early in a spec with variations: "
                                "every init state's clean episode is the reference the objective compares with "
                                "(got clean)"),
        ({"width": 0.2}, "protocol.sequential: can stop none of the 20 random episodes a task before the last: "
                         "looking every 5 from 5, no earlier look can find an interval 0.2 wide at alpha 0.05 "
                         "(widen width, plan more episodes, or leave random out of phases; got width 0.2)"),
    ],
)  # fmt: skip
def test_a_bad_sequential_rule_names_its_field(spec_writer, rule, message):
    lines = problems(spec_writer(sequential(**rule)))
    assert any(line.startswith(f"smoke.yaml: {message}") for line in lines), lines


def feasibility(**settings):
    """An edit giving the smoke spec a feasibility check inside its search (`settings`)."""

    def edit(raw):
        raw["protocol"]["feasibility"] = settings

    return edit


def test_a_feasibility_check_is_filled_in_and_hashed_only_where_set(spec_writer, smoke_spec):
    checked = load_spec(spec_writer(feasibility(), "checked.yaml"))
    assert checked.protocol.feasibility.oracle == "scripted"
    assert smoke_spec.protocol.feasibility is None and "feasibility" not in smoke_spec.to_dict()["protocol"]
    assert checked.to_dict()["protocol"]["feasibility"] == {"oracle": "scripted"}
    assert checked.hash != smoke_spec.hash
    assert load_spec(spec_writer(feasibility(oracle="scripted"), "written.yaml")).hash == checked.hash
    unchanged = load_spec(spec_writer(lambda raw: None, "unchanged.yaml"))
    assert unchanged.hash == smoke_spec.hash  # absent: the spec as it was


def test_every_oracle_a_spec_may_name_is_one_evabench_has():
    from evabench.harness.feasible import ORACLES
    from evabench.validation import load_schema

    schema = load_schema("spec.schema.json")["properties"]["protocol"]["properties"]["feasibility"]
    assert schema["properties"]["oracle"]["enum"] == list(ORACLES)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"oracle": "human"}, "protocol.feasibility.oracle: must be one of scripted (got 'human')"),
        ({"oracles": "scripted"}, "protocol.feasibility.oracles: unknown key; did you mean 'oracle'?"),
    ],
)  # fmt: skip
def test_a_bad_feasibility_check_names_its_field(spec_writer, settings, message):
    assert one_problem(spec_writer, feasibility(**settings)) == f"smoke.yaml: {message}"


def test_a_feasibility_check_needs_a_search(tmp_path):
    raw = yaml.safe_load((SPECS / "eva-libero-lite-clean.yaml").read_text())
    raw["protocol"]["feasibility"] = {}
    path = tmp_path / "clean.yaml"
    path.write_text(yaml.safe_dump(raw))
    assert problems(path) == [
        "clean.yaml: protocol.feasibility: the spec has no variations, so no episode is searched and the oracle "
        "would never run (got oracle scripted)"
    ]


def test_a_clean_only_spec_may_stop_its_clean_phase_and_nothing_else(tmp_path):
    raw = yaml.safe_load((SPECS / "eva-libero-lite-clean.yaml").read_text())
    path = tmp_path / "clean.yaml"
    raw["protocol"]["sequential"] = {"phases": ["clean"]}
    path.write_text(yaml.safe_dump(raw))
    assert load_spec(path).protocol.sequential.covers("clean")
    raw["protocol"]["sequential"] = {"phases": ["clean", "random"]}
    path.write_text(yaml.safe_dump(raw))
    assert problems(path) == [
        "clean.yaml: protocol.sequential.phases: the spec has no variations, so no random phase runs (got random)"
    ]
