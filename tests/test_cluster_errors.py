"""A cluster that cannot run the request ends the command at once with a clear
error (Ray alone would retry its connection for minutes, and Tune would keep an
unsatisfiable trial pending forever)."""

from __future__ import annotations

import pytest

from rsp_rllib.experiments.cli import main
from rsp_rllib.experiments.cluster import ClusterError, _host_port, check_fits
from tests.sweeps.ray_procs import free_ports


def test_check_fits_names_every_run_and_resource_short():
    check_fits({"a": {"CPU": 2.0}}, cluster={"CPU": 2.0})
    with pytest.raises(ClusterError) as err:
        check_fits(
            {"a": {"CPU": 3.0}, "b": {"CPU": 1.0, "GPU": 1.0}, "c": {"CPU": 1.0}},
            cluster={"CPU": 2.0},
        )
    msg = str(err.value)
    assert "a needs CPU=3 (cluster: 2)" in msg
    assert "b needs GPU=1 (cluster: 0)" in msg
    assert "c needs" not in msg and "--num-env-runners" in msg


@pytest.mark.parametrize(
    ("address", "expected"),
    [
        ("auto", None),
        ("127.0.0.1:6379", ("127.0.0.1", 6379)),
        ("ray://head:10001", ("head", 10001)),
        ("[::1]:6379", ("::1", 6379)),
    ],
)
def test_address_forms(address, expected):
    assert _host_port(address) == expected


def test_a_malformed_address_is_named():
    with pytest.raises(ClusterError, match="'head:port' is not host:port"):
        _host_port("head:port")


def test_sweep_to_an_address_where_nothing_answers(tmp_path, capsys):
    (port,) = free_ports(1)
    rc = main(
        ["sweep", "paper_grid", "--smoke", "--algos", "mappo", "--address",
         f"127.0.0.1:{port}", "--storage", str(tmp_path)]
    )  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert f"no Ray cluster answers at '127.0.0.1:{port}'" in err
    assert not list(tmp_path.iterdir())  # Nothing written.


def test_train_with_ray_address_where_nothing_answers(tmp_path, capsys, monkeypatch):
    (port,) = free_ports(1)
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    rc = main(
        ["train", "--algo", "mappo", "--env", "builtin/same_action", "--steps",
         "1000", "--out", str(tmp_path / "run")]
    )  # fmt: skip
    assert rc == 2
    assert f"no Ray cluster answers at '127.0.0.1:{port}'" in capsys.readouterr().err


def test_sweep_whose_trials_cannot_fit_the_cluster(tmp_path, capsys):
    rc = main(
        ["sweep", "paper_grid", "--smoke", "--algos", "qmix", "--tasks",
         "builtin/same_action", "--num-env-runners", "4", "--gpus-per-learner", "1",
         "--num-cpus", "2", "--storage", str(tmp_path)]
    )  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "qmix on builtin/same_action needs CPU=5 (cluster: 2)" in err
    assert "qmix on builtin/same_action needs GPU=1 (cluster: 0)" in err
    assert not list(tmp_path.glob("*.plan.json"))  # Nothing started.

    import ray

    assert not ray.is_initialized()  # The Ray it started is shut down.
