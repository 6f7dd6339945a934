"""Grid files: the named grids load under both presets; bad fields get one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sorl.cli import main
from sorl.experiments.plan.grid import GridError, grids_in_all, load_grid, load_grids
from sorl.experiments.run.manifest import prepare_results
from tests.experiments.conftest import MINI


@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_named_grids_load(preset: str) -> None:
    fig5, fig6 = load_grids("all", preset)
    assert [v.name for v in fig5.variants] == ["ddpg-a", "so-ddpg-a", "ddpg-b", "so-ddpg-b"]
    assert {v.label for v in fig6.variants} == {None, "gaussian", "step", "ramp"}
    assert fig5.env_kwargs["track"] == "road/g-track-1"
    assert fig5.seeds == (2 if preset == "quick" else 5)
    if preset == "paper":
        assert fig5.episodes == 2000 and fig5.max_steps() == 3000
    # fig6's DDPG and gaussian runs are fig5's reward-A runs: trained once
    ids5 = {r.run_id for r in fig5.runs()}
    shared = [r for r in fig6.runs() if r.run_id in ids5]
    assert len(shared) == 2 * fig5.seeds
    for r in fig5.runs():
        assert r.config["stop_return"] == fig5.target[r.config["env_kwargs"]["reward"]]


def test_seeds_override_and_plan_hash() -> None:
    g2 = load_grid(str(MINI), "quick", seeds=3)
    assert len(g2.runs()) == 6
    assert g2.plan_hash() == load_grid(str(MINI), "quick").plan_hash()  # seeds not in it


BASE = MINI.read_text()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: s.replace("episodes = 6", "episodez = 6"), "unknown field 'episodez'"),
        (lambda s: s.replace("episodes = 6", "episodes = -1"), "episodes must be >= 1"),
        (lambda s: s.replace("episodes = 6", 'episodes = "six"'), "episodes must be int"),
        (lambda s: s.replace('algo = "so-ddpg"', 'algo = "so-dqn"'), "unknown algorithm"),
        (lambda s: s.replace("actor_lr", "x").replace("batch_size = 16\n\n[settings.surv",
                                                        "batch_size = 0\n\n[settings.surv"),
         "batch_size must be > 0"),
        (lambda s: s.replace("[settings]\n", "[settings]\nseed = 3\n"),
         "settings.seed is set by the grid itself"),
        (lambda s: s.replace("target = 40.0", 'target = "high"'), "target must be"),
        (lambda s: s.replace("target = 40.0", "target = { paper-a = 1.0 }"),
         "target has no 'default' entry"),
        (lambda s: s.replace('name = "so-ddpg"\n', 'name = "ddpg"\n'), "used twice"),
        (lambda s: s.replace('pairs = [["so-ddpg", "ddpg"]]', 'pairs = [["so", "ddpg"]]'),
         "unknown variant 'so'"),
        (lambda s: s.replace("[preset.quick]", "[preset.quick]\nvariant = []"),
         "unknown field 'variant'"),
        (lambda s: s.replace("[settings.survival]", "[settings.survival]\nlabl = 'step'"),
         "unknown setting"),
        (lambda s: s + "\n[oops", "not valid TOML"),
    ],
)
def test_bad_grid_fields(tmp_path: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "g.toml"
    p.write_text(edit(BASE))
    with pytest.raises(GridError, match=message.replace("(", r"\(").replace("[", r"\[")) as e:
        load_grid(str(p), "quick")
    assert "\n" not in str(e.value)


def test_unknown_preset_and_grid(tmp_path: Path) -> None:
    with pytest.raises(GridError, match="unknown preset 'huge'"):
        load_grid(str(MINI), "huge")
    with pytest.raises(GridError, match="unknown grid 'fig7'"):
        load_grid("fig7")


def test_cli_bad_input_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["reproduce", "fig7", "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown grid 'fig7'" in err
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace("eval_every = 2", "eval_every = 0"))
    assert main(["reproduce", str(bad), "--results", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "eval_every must be >= 1" in err
    assert main(["reproduce", "fig5", "--preset", "huge"]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no manifest.json" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_results_dir_of_another_grid_or_preset_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    res = tmp_path / "res"
    res.mkdir()
    manifest = {"version": 1, "token": "t", "preset": "quick", "invocations": [],
                "grids": {"other": {"plan_hash": "x", "variants": {}}}}
    (res / "manifest.json").write_text(json.dumps(manifest))
    before = (res / "manifest.json").read_bytes()
    assert main(["reproduce", str(MINI), "--preset", "quick", "--results", str(res)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds grid(s) other, not mini" in err
    assert main(["reproduce", str(MINI), "--preset", "paper", "--results", str(res)]) == 2
    assert "holds preset 'quick'" in capsys.readouterr().err
    assert (res / "manifest.json").read_bytes() == before  # refused: nothing written
    manifest["grids"] = {"mini": {"plan_hash": "x", "variants": {}}}
    (res / "manifest.json").write_text(json.dumps(manifest))
    before = (res / "manifest.json").read_bytes()
    assert main(["reproduce", str(MINI), "--preset", "quick", "--results", str(res)]) == 2
    assert "another definition of grid mini" in capsys.readouterr().err
    assert (res / "manifest.json").read_bytes() == before
    assert sorted(p.name for p in res.iterdir()) == ["manifest.json"]
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    assert main(["reproduce", str(MINI), "--preset", "quick", "--results", str(stranger)]) == 2
    assert "not a sorl results directory" in capsys.readouterr().err
    protocol = tmp_path / "protocol"  # a protocol committed before the first run is no stranger
    protocol.mkdir()
    (protocol / "PROTOCOL.md").write_text("# protocol")
    m = prepare_results(protocol, [load_grid(str(MINI), "quick")], "quick")
    assert set(m["grids"]) == {"mini"}


def test_all_is_the_grids_marked_in_all() -> None:
    assert grids_in_all() == ["fig5", "fig6"]
    assert [g.name for g in load_grids("all", "quick")] == ["fig5", "fig6"]


def test_include_merges_the_recipe_beneath_the_grid(tmp_path: Path) -> None:
    (tmp_path / "recipes").mkdir()
    recipe, rest = BASE.split("[[variant]]", 1)
    recipe = recipe.replace('name = "mini"\n', "").replace(
        'title = "mini: DDPG vs SO-DDPG on InvertedPendulum-v5"\n', "")
    (tmp_path / "recipes" / "r.toml").write_text(recipe)
    grid = tmp_path / "g.toml"
    grid.write_text('name = "mini"\ninclude = "recipes/r.toml"\n[settings.ddpg]\nbatch_size = 8'
                    '\n\n[[variant]]' + rest)
    g, ref = load_grid(str(grid), "quick"), load_grid(str(MINI), "quick")
    assert g.settings["ddpg"] == {**ref.settings["ddpg"], "batch_size": 8}  # merged, grid wins
    assert g.env_kwargs == ref.env_kwargs and g.episodes == ref.episodes
    assert [p.name for p, _sha in g.includes] == ["r.toml"]
    grid.write_text(grid.read_text().replace("batch_size = 8", "batch_size = 16"))
    g = load_grid(str(grid), "quick")  # the same settings: the same runs and plan
    assert [r.run_id for r in g.runs()] == [r.run_id for r in ref.runs()]
    assert g.plan_hash() == ref.plan_hash()


def test_a_variant_includes_a_learner_recipe(tmp_path: Path) -> None:
    """A variant's ``include`` merges the recipe's settings beneath the variant's own: the same
    runs as the settings written out; a recipe that changes the environment is refused."""
    (tmp_path / "recipes").mkdir()
    (tmp_path / "recipes" / "r.toml").write_text(
        '[settings.survival]\ngate = "threshold"\nthreshold = 0.3\n')
    spelled = BASE.replace('name = "so-ddpg"\nalgo = "so-ddpg"\n', 'name = "so-ddpg"\n'
                           'algo = "so-ddpg"\nsettings = { survival = { gate = "threshold", '
                           'threshold = 0.2 } }\n')  # fmt: skip
    included = BASE.replace('name = "so-ddpg"\nalgo = "so-ddpg"\n', 'name = "so-ddpg"\n'
                            'algo = "so-ddpg"\ninclude = "recipes/r.toml"\n'
                            'settings = { survival = { threshold = 0.2 } }\n')  # fmt: skip
    assert spelled != BASE and included != BASE
    (tmp_path / "a.toml").write_text(spelled)
    (tmp_path / "b.toml").write_text(included)
    a = load_grid(str(tmp_path / "a.toml"), "quick")
    b = load_grid(str(tmp_path / "b.toml"), "quick")
    assert b.variants[1].settings["survival"] == {"gate": "threshold", "threshold": 0.2}
    # a second variant including the same recipe gets its settings too
    (tmp_path / "c.toml").write_text(included + '[[variant]]\nname = "so-ddpg-2"\n'
                                     'algo = "so-ddpg"\ninclude = "recipes/r.toml"\n')
    c = load_grid(str(tmp_path / "c.toml"), "quick")
    assert c.variants[-1].settings["survival"] == {"gate": "threshold", "threshold": 0.3}
    assert [p.name for p, _sha in c.includes] == ["r.toml"]
    assert [r.run_id for r in b.runs()] == [r.run_id for r in a.runs()]
    assert [p.name for p, _sha in b.includes] == ["r.toml"]
    (tmp_path / "recipes" / "r.toml").write_text('[env_kwargs]\nmax_episode_steps = 7\n')
    with pytest.raises(GridError, match=r"r\.toml sets the environment; a variant.s recipe"):
        load_grid(str(tmp_path / "b.toml"), "quick")


@pytest.mark.parametrize(
    ("recipe", "message"),
    [
        (None, "include 'recipes/r.toml' of g.toml not found"),
        ('include = "r.toml"\n', "include cycle g.toml -> r.toml -> r.toml"),
        ('name = "x"\n', "recipe r.toml: unknown field 'name'"),
        ("seeds = 'two'\n", "recipe r.toml: seeds must be int"),
    ],
)
def test_bad_include(tmp_path: Path, recipe: str | None, message: str) -> None:
    (tmp_path / "recipes").mkdir()
    if recipe is not None:
        (tmp_path / "recipes" / "r.toml").write_text(recipe)
    grid = tmp_path / "g.toml"
    grid.write_text('include = "recipes/r.toml"\n' + BASE)
    with pytest.raises(GridError, match=message) as e:
        load_grid(str(grid), "quick")
    assert "\n" not in str(e.value)


def test_code_pin_refuses_other_code_before_anything_is_written(tmp_path: Path) -> None:
    from sorl.experiments.run.manifest import ResultsError
    from sorl.experiments.run.runner import check_code, run_grids

    text = MINI.read_text()
    pinned = tmp_path / "pinned.toml"
    pinned.write_text(text.replace('seeds = 2\n', 'seeds = 2\ncode = "0123abcd"\n', 1)
                      + '\n[preset.smoke]\ncode = ""\n')
    g = load_grid(str(pinned), "quick")
    plain = load_grid(str(MINI), "quick")
    assert g.code == "0123abcd"
    # bookkeeping: the same runs and plan as the grid without the pin
    assert [r.run_id for r in g.runs()] == [r.run_id for r in plain.runs()]
    assert g.plan_hash() == plain.plan_hash()
    check_code([g], have="0123abcd" + "e" * 32)  # its commit: runs
    for have in ("fedcba98" * 5, "0123abcd" + "e" * 32 + "-dirty"):
        with pytest.raises(ResultsError, match=r"git worktree add \.\./sorl-0123abcd 0123abcd"):
            check_code([g], have=have)
    res = tmp_path / "res"
    with pytest.raises(ResultsError, match="trains on sorl 0123abcd"):
        run_grids([g], res, "quick", workers=1, progress=False)  # this sorl is not 0123abcd
    assert not res.exists()
    check_code([load_grid(str(pinned), "smoke")], have="fedcba98" * 5)  # a preset unpins
    pinned.write_text(text.replace('seeds = 2\n', 'seeds = 2\ncode = "main"\n', 1))
    with pytest.raises(GridError, match="code must be a git commit"):
        load_grid(str(pinned), "quick")


def test_target_at_is_checked_and_enters_only_its_grids_plan(tmp_path: Path) -> None:
    text = MINI.read_text()
    g = tmp_path / "marks.toml"
    marks = text.replace("[settings]\n", "[settings]\neval_marks = [10, 20]\n", 1)
    g.write_text(marks + "\n[target_at.default]\n10 = 9.5\n20 = 19.0\n")
    grid = load_grid(str(g), "quick")
    assert grid.target_at == {"default": {10: 9.5, 20: 19.0}}
    assert grid.target_at_for(grid.variants[0]) == {10: 9.5, 20: 19.0}
    plain = tmp_path / "plain.toml"
    plain.write_text(marks)
    # run ids are the same; the plan (what the grid means) now says what R* at 10 and 20 are
    assert [r.run_id for r in grid.runs()] == [r.run_id for r in load_grid(str(plain)).runs()]
    assert grid.plan_hash() != load_grid(str(plain), "quick").plan_hash()
    m = prepare_results(tmp_path / "res", [grid], "quick")
    assert m["grids"]["mini"]["variants"]["ddpg"]["target_at"] == {"10": 9.5, "20": 19.0}
    for bad, msg in ((marks + "\n[target_at.default]\n30 = 1.0\n", "no return at step 30; add "
                      "it to settings.eval_marks"),
                     (marks + "\n[target_at.paper-b]\n10 = 1.0\n", "target has no 'paper-b'"),
                     (marks + '\n[target_at.default]\n10 = "x"\n', "must be a finite number")):
        g.write_text(bad)
        with pytest.raises(GridError, match=msg):
            load_grid(str(g), "quick")


@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_the_mechanism_grid_is_the_protocols(preset: str) -> None:
    """experiments/mechanism.toml (docs/results/mechanism/PROTOCOL.md): 16 seed pairs from seed
    100, H 600, the paired claim on escape (500 m) and convergence, pinned to its code."""
    g = load_grid("mechanism", preset)
    assert [v.name for v in g.variants] == ["ddpg", "so-ddpg-c"] and g.pairing == "seed"
    (c,) = g.claims
    assert (c.kind, c.endpoints, c.escape_m, c.alpha, c.correction) == (
        "paired", ("escape", "converged"), 500.0, 0.05, "holm")
    assert g.target_at == {"paper-a": {1000: 75215.7, 2000: 158338.7}}
    if preset == "paper":
        assert g.seed_list() == list(range(100, 116)) and g.episodes == 600
        assert g.max_steps() == 3000
        assert g.target == {"paper-a": 241245.2, "paper-b": 169521.6}  # this setting's R*
        assert len(g.code) == 40  # the protocol's code
        assert g.env_kwargs["angles"] == "lineage" and g.env_kwargs["start_m"] == 100.0
    else:
        assert g.code == "" and g.seed_list() == [100, 101]
    # the arms of one seed share their random streams: the same seed in both
    by_seed = {}
    for r in g.runs():
        by_seed.setdefault(r.seed, []).append(r.config["seed"])
    assert all(s == [k, k] for k, s in by_seed.items())
