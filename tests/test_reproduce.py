"""lerobot-ximitator-reproduce: the protocols parse, the smoke protocol runs end to end, re-runs skip
finished cells, resume an interrupted one from its last checkpoint (or redo it without one), and the
tables aggregate over seeds."""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest
from commands import run_command

from lerobot_ximitator.cli.reproduce import (
    PROTOCOLS_DIR,
    ReproduceConfig,
    Runner,
    VariantSpec,
    main,
    parse_config,
)
from lerobot_ximitator.cli.reproduce_report import markdown_table


def test_every_shipped_protocol_parses_and_an_override_wins():
    names = sorted(p.stem for p in PROTOCOLS_DIR.glob("*.json"))
    assert {"smoke", "cpu_metaworld", "paper_metaworld", "n_sweep"} <= set(names)
    for name in names:
        cfg = parse_config([f"--protocol={name}"])
        assert cfg.name == name and cfg.variants and cfg.output_dir == f"outputs/reproduce/{name}"
    cfg = parse_config(["--protocol=cpu_metaworld", "--steps=5", "--jobs=2"])
    assert cfg.steps == 5 and cfg.jobs == 2 and len(cfg.seeds) >= 2
    paper = parse_config(["--protocol=paper_metaworld"])
    assert len(paper.tasks) == 10 and len(paper.seeds) == 3 and paper.eval_episodes == 300
    modes = {a for v in paper.variants for a in v.args}
    assert {
        f"--policy.interaction.mode={m}" for m in ("sep_aux", "uni_aux", "hybrid", "mba_cascade")
    } <= modes
    sweep = parse_config(["--protocol=n_sweep"])
    assert [a for v in sweep.variants for a in v.args if "n_cond_steps" in a] == [
        f"--policy.interaction.n_cond_steps={n}" for n in (4, 16)
    ]  # N = 8 is the default: compare_metaworld's x_dp3 cells, reused
    for protocol in ("compare_metaworld", "n_sweep", "x_dp3_n4", "paper_metaworld"):  # their recipe: 0
        for v in parse_config([f"--protocol={protocol}"]).variants:
            if v.policy_type == "x_dp3":
                assert "--policy.interaction.rest_past_prob=0" in v.args, (protocol, v.name)
    assert sweep.reuse == {"N=8": "compare_metaworld/x_dp3"}
    n4 = parse_config(["--protocol=x_dp3_n4"])  # the sweep's N = 4 on the other task; the rest reused
    assert [v.name for v in n4.variants if v.name not in n4.reuse] == ["x_dp3_n4"]
    assert n4.variants[0].args[0] == "--policy.interaction.n_cond_steps=4"
    assert set(n4.reuse.values()) == {f"compare_metaworld/{v}" for v in ("x_dp3", "dp3", "sep_aux")}
    rest_dp3 = parse_config(["--protocol=x_dp3_rest_past"])  # x_rise's fix on x_dp3 at N = 8
    assert [v.name for v in rest_dp3.variants if v.name not in rest_dp3.reuse] == ["x_dp3_rest_past"]
    assert rest_dp3.reuse["N=4"] == "n_sweep/N=4"
    hole = parse_config(["--protocol=x_dp3_rest_past_hole"])  # the same fix on the other task
    assert [v.name for v in hole.variants if v.name not in hole.reuse] == ["x_dp3_rest_past"]
    assert hole.reuse["N=4"] == "x_dp3_n4/x_dp3_n4" and hole.tasks == n4.tasks and hole.seeds == n4.seeds
    rest = parse_config(["--protocol=x_rise_rest_past"])  # one new variant; the rest are x_rise_study's
    assert [v.name for v in rest.variants if v.name not in rest.reuse] == ["x_rise_rest_past"]
    assert set(rest.reuse.values()) == {f"x_rise_study/{v}" for v in ("x_rise", "rise", "x_rise_sep_aux")}
    late = parse_config(["--protocol=x_rise_late_past"])  # inference only: every checkpoint is x_rise_study's
    assert {v.name: v.checkpoint_of for v in late.variants if v.checkpoint_of} == {
        f"{v}_late_past": v for v in ("x_rise", "x_rise_noise", "x_rise_residual", "x_rise_rescaled")}  # fmt: skip
    assert all(v.name in late.reuse or v.checkpoint_of for v in late.variants)


def test_an_unknown_protocol_names_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="shipped protocols: .*smoke"):
        parse_config(["--protocol=nope"])


def test_the_table_is_mean_and_std_over_seeds_with_the_papers_number():
    cfg = ReproduceConfig(
        name="t", tasks=["reach-v3", "push-v3"], seeds=[0, 1],
        variants=[VariantSpec("x", "x_dp3", paper=62.15), VariantSpec("y", "dp3")],
    )  # fmt: skip
    rows = [
        {"task": "reach-v3", "variant": "x", "seed": 0, "success": 0.5},
        {"task": "reach-v3", "variant": "x", "seed": 1, "success": 0.7},
        {"task": "push-v3", "variant": "x", "seed": 0, "success": 0.1},
        {"task": "push-v3", "variant": "x", "seed": 1, "success": 0.3},
        {"task": "reach-v3", "variant": "y", "seed": 0, "success": 0.2},
    ]
    table = markdown_table(rows, cfg)
    x_row = next(line for line in table.splitlines() if line.startswith("| x |"))
    # reach: 60 +- 10; push: 20 +- 10; average: seed means 30 and 50 -> 40 +- 10
    assert x_row == "| x | 60.0 +- 10.0 (n=2) | 20.0 +- 10.0 (n=2) | 40.0 +- 10.0 (n=2) | 62.1 |"
    y_row = next(line for line in table.splitlines() if line.startswith("| y |"))
    # y's seed 0 has reach-v3 only: no average (it would read as reach-v3's number)
    assert y_row == "| y | 20.0 +- 0.0 (n=1) | - | - | - |"
    assert "5 of 8 cells done" in table


def test_cells_run_seed_major_so_a_partial_run_leaves_paired_seeds(tmp_path):
    cfg = ReproduceConfig(tasks=["door-open-v3"], seeds=[0, 1],
                          variants=[VariantSpec("a", "x_dp3"), VariantSpec("b", "dp3")],
                          output_dir=str(tmp_path))  # fmt: skip
    order = [(c.seed, c.variant.name) for c in Runner(cfg).cells]
    assert order == [(0, "a"), (0, "b"), (1, "a"), (1, "b")]


def test_a_resumed_protocol_records_only_the_demos_its_remaining_cells_need(tmp_path, monkeypatch):
    cfg = ReproduceConfig(tasks=["door-open-v3", "reach-v3"], seeds=[0, 1],
                          variants=[VariantSpec("a", "x_dp3"), VariantSpec("b", "dp3")],
                          output_dir=str(tmp_path))  # fmt: skip
    runner = Runner(cfg)
    for cell in runner.cells:  # every door-open cell done; reach-v3 seed 1 has one of its two
        if cell.task == "door-open-v3" or (cell.seed == 1 and cell.variant.name == "a"):
            cell.directory(runner.out).mkdir(parents=True)
            (cell.directory(runner.out) / "result.json").write_text("{}")
    assert runner.datasets_needed() == [("reach-v3", 0), ("reach-v3", 1)]
    recorded = []
    monkeypatch.setattr(Runner, "dataset", lambda self, task, seed: recorded.append((task, seed)))
    monkeypatch.setattr(Runner, "_finish", lambda self, cell: {})
    monkeypatch.setattr(Runner, "write_results", lambda self: None)
    runner.run()
    assert recorded == [("reach-v3", 0), ("reach-v3", 1)]
    cfg.record_only = True  # recording a protocol's demos means all of them
    recorded.clear()
    Runner(cfg).run()
    assert recorded == [(t, s) for t in cfg.tasks for s in cfg.seeds]


def _result(variant: str, seed: int, successes: list[int]) -> dict:
    """A finished cell's result.json (as the runner writes it) on door-open-v3."""
    return {"task": "door-open-v3", "variant": variant, "policy_type": "x_dp3", "seed": seed,
            "success": sum(successes) / len(successes), "episodes": len(successes), "successes": successes}  # fmt: skip


def test_a_reused_variant_takes_the_other_protocols_cell_and_refuses_another_recipe(tmp_path, capsys):
    def protocol(name: str, variants: list[VariantSpec], **kw) -> ReproduceConfig:
        return ReproduceConfig(name=name, tasks=["door-open-v3"], seeds=[0, 1], variants=variants,
                               output_dir=str(tmp_path / name), **kw)  # fmt: skip

    base = protocol("base", [VariantSpec("x_dp3", "x_dp3")])
    Runner(base).out.mkdir(parents=True)
    (Runner(base).out / "protocol.json").write_text(json.dumps(asdict(base)))
    done = Runner(base).cells[0]  # seed 0 done there, seed 1 not yet
    done.directory(Runner(base).out).mkdir(parents=True)
    (done.directory(Runner(base).out) / "result.json").write_text(json.dumps(_result("x_dp3", 0, [1, 0])))
    ours = protocol("ours", [VariantSpec("new", "x_dp3", ["--policy.interaction.translation_noise_std=0.2"]),
                             VariantSpec("old", "x_dp3")], reuse={"old": "base/x_dp3"})  # fmt: skip
    runner = Runner(ours)
    for cell in runner.cells:  # the variant this protocol trains is done already
        if cell.variant.name == "new":
            cell.directory(runner.out).mkdir(parents=True)
            (cell.directory(runner.out) / "result.json").write_text(
                json.dumps(_result("new", cell.seed, [0, 0]))
            )
    assert runner.datasets_needed() == []  # reused cells need no demos here
    capsys.readouterr()
    runner.run()
    out = capsys.readouterr().out
    copied = json.loads((runner.out / "cells" / "door-open-v3" / "old" / "seed0" / "result.json").read_text())
    assert copied["variant"] == "old" and copied["successes"] == [1, 0]
    assert copied["reused_from"] == "base/cells/door-open-v3/x_dp3/seed0"
    assert not (runner.out / "cells" / "door-open-v3" / "old" / "seed1").exists()
    assert "door-open-v3 / old / seed 1: not done yet in base/x_dp3" in out

    other = protocol("other", [VariantSpec("old", "x_dp3")], reuse={"old": "base/x_dp3"}, steps=10)
    with pytest.raises(ValueError, match=r"differ in \['steps'\]"):
        Runner(other).run()
    with pytest.raises(ValueError, match="reuse maps variant names"):
        protocol("bad", [VariantSpec("old", "x_dp3")], reuse={"missing": "base/x_dp3"})
    (Runner(base).out / "protocol.json").unlink()  # cells without their recipe: refused, not trusted
    with pytest.raises(FileNotFoundError, match="no protocol.json"):
        Runner(protocol("later", [VariantSpec("old", "x_dp3")], reuse={"old": "base/x_dp3"})).run()


def test_a_checkpoint_of_variant_evaluates_its_source_checkpoint_with_its_own_eval_args(
    tmp_path, monkeypatch, capsys
):
    """An inference-only variant: no demos, no training; the source's checkpoint (trained here, or in the
    protocol a reused source comes from) goes to lerobot-eval with the variant's eval_args."""
    late = ["--policy.interaction.action_past_from_step=16"]
    base = ReproduceConfig(name="base", tasks=["door-open-v3"], seeds=[0, 1], variants=[VariantSpec("x", "x_rise")],
                           output_dir=str(tmp_path / "base"))  # fmt: skip
    ours = ReproduceConfig(name="ours", tasks=["door-open-v3"], seeds=[0, 1], output_dir=str(tmp_path / "ours"),
                           variants=[VariantSpec("x", "x_rise"), VariantSpec("x_late", "x_rise", eval_args=late, checkpoint_of="x"),
                                     VariantSpec("y", "x_rise", ["--policy.interaction.mode=sep_aux"]),
                                     VariantSpec("y_late", "x_rise", eval_args=late, checkpoint_of="y")],
                           reuse={"x": "base/x"})  # fmt: skip
    base_out, out = Path(base.output_dir), Path(ours.output_dir)
    base_out.mkdir(parents=True)
    (base_out / "protocol.json").write_text(json.dumps(asdict(base)))
    for root, variant in ((base_out, "x"), (out, "y")):  # seed 0 trained (x in base, y here); seed 1 not yet
        cell = root / "cells" / "door-open-v3" / variant / "seed0"
        (cell / "train" / "checkpoints" / "last" / "pretrained_model").mkdir(parents=True)
        (cell / "train" / "checkpoints" / "last" / "pretrained_model" / "config.json").write_text("{}")
        (cell / "result.json").write_text(json.dumps({**_result(variant, 0, [0, 0]), "commit": "abc"}))
    calls = []

    def fake_eval(runner, args, log):
        calls.append(args)
        evaluation = Path(next(a for a in args if a.startswith("--output_dir=")).split("=", 1)[1])
        evaluation.mkdir(parents=True)
        info = {
            "overall": {"pc_success": 50.0, "n_episodes": 2},
            "per_task": [{"metrics": {"successes": [True, False]}}],
        }
        (evaluation / "eval_info.json").write_text(json.dumps(info))

    monkeypatch.setattr(Runner, "_run", fake_eval)
    runner = Runner(ours)
    needed = runner.datasets_needed()
    assert needed == [("door-open-v3", 1)]  # only y seed 1 trains here; the evaluations need none
    monkeypatch.setattr(
        Runner, "dataset", lambda self, task, seed: pytest.fail("no demos or training in this test")
    )
    for cell in runner.cells:
        if cell.seed == 0:
            runner._finish(cell)
    assert [Path(a[1].split("=", 1)[1]).relative_to(tmp_path).parts[:4] for a in calls] == [
        ("base", "cells", "door-open-v3", "x"), ("ours", "cells", "door-open-v3", "y")]  # fmt: skip
    assert all(a[-1] == late[0] and a[0].endswith("lerobot-eval") for a in calls)
    got = json.loads((out / "cells" / "door-open-v3" / "x_late" / "seed0" / "result.json").read_text())
    assert got["checkpoint_of"] == "base/cells/door-open-v3/x/seed0" and got["checkpoint_commit"] == "abc"
    assert got["successes"] == [1, 0] and got["variant"] == "x_late"
    assert json.loads((out / "cells" / "door-open-v3" / "y_late" / "seed0" / "result.json").read_text())[
        "checkpoint_of"] == "ours/cells/door-open-v3/y/seed0"  # fmt: skip
    capsys.readouterr()
    late_seed1 = next(c for c in runner.cells if c.seed == 1 and c.variant.name == "x_late")
    assert runner._finish(late_seed1) is None and len(calls) == 2  # its checkpoint is not trained yet
    assert "not done yet in its checkpoint's variant x" in capsys.readouterr().out

    def protocol(*variants: VariantSpec, **kw) -> ReproduceConfig:
        return ReproduceConfig(tasks=["door-open-v3"], variants=[VariantSpec("x", "x_rise"), *variants], **kw)

    for bad in (
        VariantSpec("z", "x_rise", checkpoint_of="nope"),
        VariantSpec("z", "x_dp3", checkpoint_of="x"),
    ):
        with pytest.raises(
            ValueError, match="checkpoint_of must name a variant of this protocol that trains"
        ):
            protocol(bad)
    with pytest.raises(ValueError, match="it trains nothing, so it takes no training args"):
        protocol(VariantSpec("z", "x_rise", ["--steps=3"], checkpoint_of="x"))


def test_unknown_env_or_task_is_a_clear_error():
    with pytest.raises(ValueError, match="not supported by x_metaworld"):
        ReproduceConfig(tasks=["push"], variants=[VariantSpec("x", "x_dp3")])
    with pytest.raises(ValueError, match="not an x_fetch task"):
        ReproduceConfig(env="fetch", tasks=["reach-v3"], variants=[VariantSpec("x", "x_dp3")])
    assert ReproduceConfig(env="fetch", tasks=["push"], variants=[VariantSpec("x", "x_dp3")]).env == "fetch"
    with pytest.raises(ValueError, match="no scripted expert for Adroit hammer"):
        ReproduceConfig(env="adroit", tasks=["door", "hammer"], variants=[VariantSpec("x", "x_dp3")])
    assert ReproduceConfig(env="adroit", tasks=["door"], variants=[VariantSpec("x", "x_dp3")]).env == "adroit"


def _served_run(runner: Runner, args: list[str], log: Path) -> None:
    """``Runner._run`` with each stage's command started from the tests' fork server (tests/zygote.py):
    the same command lines, logs and failure as the runner's own, without each one's 8 s of imports."""
    log.parent.mkdir(parents=True, exist_ok=True)
    proc = run_command(args, env=runner.env, timeout=900)
    log.write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise RuntimeError(
            f"{Path(args[0]).name} failed (exit {proc.returncode}); log {log}:\n{proc.stderr[-3000:]}"
        )


def _reproduce(out: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> str:
    """``lerobot-ximitator-reproduce --protocol=smoke`` (its ``main``, in this process); returns its stdout.
    The runner's own ``_run`` (a plain subprocess per stage) runs in test_gpu_slice's dry run."""
    monkeypatch.setattr(Runner, "_run", _served_run)
    capsys.readouterr()
    main(["--protocol=smoke", f"--output_dir={out}"])
    return capsys.readouterr().out


@pytest.mark.slow
def test_the_smoke_protocol_runs_resumes_and_redoes_an_interrupted_cell(tmp_path, monkeypatch, capsys):
    out = tmp_path / "smoke"
    stdout = _reproduce(out, monkeypatch, capsys)
    assert "[2/2 cells done]" in stdout and "training dp3" in stdout
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["variant"] for r in rows) == ["dp3", "x_dp3"]
    assert all(r["episodes"] == "2" and r["commit"] for r in rows)
    for variant in ("x_dp3", "dp3"):  # the per-episode record behind the paired comparisons
        result = json.loads((out / "cells" / "reach-v3" / variant / "seed0" / "result.json").read_text())
        assert len(result["successes"]) == 2 and set(result["successes"]) <= {0, 1}
        assert result["success"] == sum(result["successes"]) / 2
        assert ("oracle_successes" in result) == (variant == "x_dp3")  # oracle_variants: x_dp3 only
        if variant == "x_dp3":
            assert (
                result["oracle_pose_error"]["translation_cm"] > 0
                and result["oracle_pose_error"]["rotation_deg"] > 0
            )
    assert len(result["successes"]) == 2
    oracle = json.loads(
        (out / "cells" / "reach-v3" / "x_dp3" / "seed0" / "oracle" / "pose_errors.json").read_text()
    )
    assert oracle["summary"]["oracle"] == "gt" and [e["seed"] for e in oracle["episodes"]] == [1000, 1001]
    md = (out / "results.md").read_text()
    assert (out / "results.png").stat().st_size > 0 and "| x_dp3 |" in md
    assert "| x_dp3 - dp3 |" in md and "| x_dp3 with true past poses - x_dp3 |" in md
    cell = out / "cells" / "reach-v3" / "x_dp3" / "seed0"
    ckpt = cell / "train" / "checkpoints" / "last" / "pretrained_model" / "config.json"
    assert json.loads(ckpt.read_text())["interaction"]["n_cond_steps"] == 4  # the variant's own args
    done_dp3 = (out / "cells" / "reach-v3" / "dp3" / "seed0" / "result.json").stat().st_mtime

    # an interrupted cell: no result.json, a half-written training directory
    (cell / "result.json").unlink()
    (cell / "train" / "checkpoints").rename(cell / "train" / "half_written")
    stdout = _reproduce(out, monkeypatch, capsys)
    assert "training x_dp3" in stdout and "training dp3" not in stdout  # only that cell again
    assert "recording" not in stdout  # the demos are kept
    assert (cell / "result.json").is_file() and not (cell / "train" / "half_written").exists()
    assert (out / "cells" / "reach-v3" / "dp3" / "seed0" / "result.json").stat().st_mtime == done_dp3


@pytest.mark.slow
def test_a_cell_killed_after_a_checkpoint_resumes_its_training_and_redoes_its_evaluation(
    tmp_path, monkeypatch, capsys
):
    smoke = json.loads((PROTOCOLS_DIR / "smoke.json").read_text())
    protocol = tmp_path / "resume.json"  # the smoke protocol's x_dp3 cell, 4 steps, a checkpoint every 2
    protocol.write_text(json.dumps({**smoke, "variants": smoke["variants"][:1], "steps": 4, "checkpoint_every": 2,
                                    "oracle_variants": [], "compare": []}))  # fmt: skip
    out = tmp_path / "out"
    cell = out / "cells" / "reach-v3" / "x_dp3" / "seed0"
    checkpoints = cell / "train" / "checkpoints"

    def killed_after_step_2(runner: Runner, args: list[str], log: Path) -> None:
        """The first training as a SIGKILL at step 3 leaves it (tests/test_faults.py): checkpoint 2
        written, ``last`` pointing at it, no later one, the command failed."""
        _served_run(runner, args, log)
        if Path(args[0]).name == "lerobot-train" and "--resume=true" not in args:
            shutil.rmtree(checkpoints / "000004")
            (checkpoints / "last").unlink()
            (checkpoints / "last").symlink_to("000002")
            raise RuntimeError("lerobot-train failed (exit -9)")

    monkeypatch.setattr(Runner, "_run", killed_after_step_2)
    with pytest.raises(RuntimeError, match="exit -9"):
        main([f"--protocol={protocol}", f"--output_dir={out}"])
    assert not (cell / "result.json").exists()

    monkeypatch.setattr(Runner, "_run", _served_run)
    capsys.readouterr()
    main([f"--protocol={protocol}", f"--output_dir={out}"])
    stdout = capsys.readouterr().out
    assert "resuming x_dp3's training from step 2 of 4" in stdout and "training x_dp3 for" not in stdout
    result = json.loads((cell / "result.json").read_text())
    assert result["resumed_from_steps"] == [2] and len(result["successes"]) == 2
    assert (cell / "train_resumed_from_2.log").is_file()
    # the resumed run went on to the protocol's last step; the intermediate checkpoint is gone
    assert sorted(p.name for p in checkpoints.iterdir()) == ["000004", "last"]
    step = json.loads((checkpoints / "last" / "training_state" / "training_step.json").read_text())
    assert step["step"] == 4

    # killed while evaluating: the training is kept, the evaluation runs again from its first episode
    (cell / "result.json").unlink()
    (cell / "eval" / "eval_info.json").write_text("{half written")
    capsys.readouterr()
    main([f"--protocol={protocol}", f"--output_dir={out}"])
    stdout = capsys.readouterr().out
    assert "evaluating 2 episodes" in stdout and "training" not in stdout
    assert json.loads((cell / "result.json").read_text())["successes"] == result["successes"]
