"""`rsp-rllib sweep` then `rsp-rllib report`, end to end on a tiny real sweep."""

import shutil

import pandas as pd
from ray.tune.utils.log import set_verbosity

from rsp_rllib.algorithms.rsp_options import RSPOptions
from rsp_rllib.experiments.cli import main
from rsp_rllib.experiments.sweeps import tuner as sweep_tuner
from rsp_rllib.experiments.sweeps.dataset import read_results


def test_sweep_bad_input_fails_before_ray(capsys, tmp_path):
    # First in the module, before its Ray fixture starts one: none may be started.
    import ray

    was_running = ray.is_initialized()
    storage = str(tmp_path)
    assert main(["sweep", "ablation", "--algos", "nope", "--storage", storage]) == 2
    assert "unknown algorithm 'nope'" in capsys.readouterr().err
    assert main(["sweep", "ablation", "--smoke", "--resume", "--storage", storage]) == 2
    assert "no sweep 'ablation-smoke' to resume" in capsys.readouterr().err
    # --collect of a sweep that never ran: the same named error, nothing written.
    assert (
        main(["sweep", "ablation", "--smoke", "--collect", "--storage", storage]) == 2
    )
    assert "no sweep 'ablation-smoke'" in capsys.readouterr().err
    assert not (tmp_path / "rsp_results").exists()
    assert ray.is_initialized() == was_running


def test_a_sweep_an_older_version_started_is_not_resumed(capsys, tmp_path):
    """Its Tune state runs the Algorithm class as the trainable: a clear error
    before Ray starts, naming what to do."""
    import json

    from rsp_rllib.experiments.sweeps.grids import plan_sweep
    from rsp_rllib.experiments.sweeps.tuner import plan_path

    plan = json.loads(plan_sweep("ablation", smoke=True).to_json())
    del plan["trial_runner"]  # As plans were saved before the field.
    with open(plan_path(str(tmp_path), "ablation-smoke"), "w") as f:
        json.dump(plan, f)
    argv = ["sweep", "ablation", "--smoke", "--storage", str(tmp_path)]
    assert main([*argv, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "was started by an older rsp_rllib" in err
    assert "its trials run as 'algorithm'" in err and "another --name" in err


def test_sweep_results_resume_and_report(ray_start, tmp_path, capsys, monkeypatch):
    # Tune's verbosity is process-wide; an earlier Tune run (verbose=1) leaves it
    # low, which must not hide the sweep's progress table.
    set_verbosity(1)
    storage = tmp_path / "storage"
    argv = [
        "sweep",
        "ablation",
        "--smoke",
        "--name",
        "e2e",
        "--algos",
        "mappo",
        "mappo-rsp",
        "--seeds",
        "1",
        "--budget",
        "6000",
        "--eval-every",
        "4000",  # Every 2nd iteration; the 3rd (last) is evaluated by the hook.
        "--storage",
        str(storage),
        "--report-every",
        "5",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "[sweep] e2e: 2/2 trials complete, 6 rows" in out
    assert "test return" in out  # Tune's own compact table.
    results = storage / "rsp_results"
    assert (results / "sweep=e2e" / "data.parquet").is_file()
    df = read_results(str(results))
    assert len(df) == 6 and df["trial_id"].nunique() == 2
    assert set(df["sweep"]) == {"e2e"} and set(df["sweep_kind"]) == {"ablation"}
    for run, g in df.groupby("run"):
        g = g.sort_values("iteration")
        assert list(g["iteration"]) == [1, 2, 3]
        assert list(g["env_steps"]) == [2000.0, 4000.0, 6000.0]
        # Greedy evaluation in the rows where it ran, and always in the last one.
        assert g["eval_episode_return_mean"].isna().tolist() == [True, False, False]
        assert (g["eval_num_episodes"].dropna() == 32).all()
        assert g["task"].eq("builtin/distinct_roles").all() and g["seed"].eq(0).all()
        assert (
            g["episode_return_mean"].notna().all()
            and g["rsa_mean"].between(1 / 3, 1).all()
        )
        assert g["trial_complete"].all() and g["trial_status"].eq("ok").all()
        # Written by the trial when it ran: a report needs no registry.
        assert g["base"].eq("mappo").all() and g["settings"].eq("{}").all()
        assert g["ideal_return"].eq(25.0).all() and g["ideal_rsa"].eq(1 / 3).all()
        if run == "mappo-rsp":
            default_beta = RSPOptions().beta  # The variant's beta in force.
            assert g["beta"].eq(default_beta).all() and g["variant"].eq("rsp").all()
            assert g["rsp_gate_mean"].between(0, 1).all()
            assert all(len(a) == 3 for a in g["rsp_gate_mean_agents"])
        else:
            assert g["beta"].isna().all() and g["rsp_gate_mean"].isna().all()
            assert g["policy_loss"].notna().all()

    # Starting it again is refused; --resume of a finished sweep re-runs nothing.
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0
    again = read_results(str(results))
    pd.testing.assert_frame_equal(
        again.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
        df.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
    )
    # --collect rewrites the same dataset from Tune's storage, running nothing.
    shutil.rmtree(results)
    assert main([*argv, "--collect"]) == 0
    assert "[sweep] e2e: collected 2 trials (2 complete of 2), 6 rows" in (
        capsys.readouterr().out
    )
    pd.testing.assert_frame_equal(
        read_results(str(results))
        .sort_values(["trial_id", "iteration"])
        .reset_index(drop=True),
        df.sort_values(["trial_id", "iteration"]).reset_index(drop=True),
    )
    # A checkout whose trial configs have another field (a new config option)
    # cannot resume it: exit 2, naming the field; --collect still reads it.
    real_space = sweep_tuner.param_space
    with monkeypatch.context() as m:
        m.setattr(
            sweep_tuner,
            "param_space",
            lambda plan, exp: {**real_space(plan, exp), "new_option": 1},
        )
        assert main([*argv, "--resume"]) == 2
        err = capsys.readouterr().err
        assert "builds trial configs with other fields (added: new_option)" in err
        assert "Traceback" not in err
        shutil.rmtree(results)
        assert main([*argv, "--collect"]) == 0
    assert len(read_results(str(results))) == 6
    # Trials that another commit started resume only with --allow-code-change
    # (refused before Ray starts; allowed with a warning).
    from rsp_rllib.experiments import code_version as code_version_module

    with monkeypatch.context() as m:
        m.setattr(
            code_version_module, "code_version", lambda root=None: "0.1.0+g0a1b2c3d4e5f"
        )
        assert main([*argv, "--resume"]) == 2
        err = capsys.readouterr().err
        assert "this checkout (0.1.0+g0a1b2c3d4e5f)" in err
        assert "--allow-code-change" in err and "Traceback" not in err
        assert main([*argv, "--resume", "--allow-code-change"]) == 0
        assert "[sweep] warning: --allow-code-change" in capsys.readouterr().err
    assert main([*argv, "--allow-code-change"]) == 2
    assert "applies to --resume only" in capsys.readouterr().err
    # --resume with other options names the difference.
    assert main([*argv[:-2], "--budget", "8000", "--resume"]) == 2
    assert "budget: saved 6000, given 8000" in capsys.readouterr().err

    assert main(["report", str(results)]) == 0
    report = storage / "report"
    assert {p.name for p in report.iterdir()} == {
        "e2e_curves.pdf",
        "e2e_curves.png",
        "e2e_final.md",
        "report.md",
    }
    table = (report / "e2e_final.md").read_text()
    assert "mappo-rsp" in table and "(n=1)" in table


def test_sweep_settings_rllib_rejects_together_exit_2(capsys, tmp_path):
    # Checked for every trial before Tune starts; Ray is shut down again.
    import ray

    argv = ["sweep", "paper_grid", "--smoke", "--algos", "mappo", "--tasks",
            "builtin/same_action", "--num-cpus", "1", "--num-env-runners", "0",
            "--storage", str(tmp_path), "--set", "train_batch_size_per_learner=250",
            "rollout_fragment_length=7"]  # fmt: skip
    was_running = ray.is_initialized()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "rsp-rllib sweep: error: the run's settings do not fit together" in err
    assert ray.is_initialized() == was_running  # Started nothing, or shut it down.
