"""The cluster path: a loopback head, `ray job submit` of a smoke sweep, Parquet out.

The head is started with ``ray start --head --block`` and a private temp dir and
token, and stopped with SIGTERM to that one process (which stops its whole
cluster). ``ray stop`` is never used: it stops every Ray on the machine.
"""

import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from rsp_rllib.experiments.sweeps.dataset import read_results
from tests.sweeps.ray_procs import (
    free_ports,
    kill_ray,
    private_ray_tmpdir,
    ray_processes,
    wait_until,
)

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


def _ray(*args, env, timeout=120):
    return subprocess.run(
        [str(BIN / "ray"), *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _listen_hosts(port: int) -> set[str]:
    return {
        c.laddr.ip
        for c in psutil.net_connections(kind="tcp")
        if c.status == psutil.CONN_LISTEN and c.laddr.port == port
    }


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("ray", path=str(BIN)) is None, reason="no ray CLI")
def test_job_submit_to_a_loopback_head(tmp_path):
    ray_tmp = private_ray_tmpdir()
    gcs, dash, client, agent_http, agent_grpc, metrics, rt_env = free_ports(7)
    env = {
        **os.environ,
        "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",  # rsp-rllib for the job
        "RAY_TMPDIR": ray_tmp,
        # Ray 2.60's token auth, with a token of this test's own (not the
        # ~/.ray/auth_token file other clusters on the machine may use).
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": secrets.token_hex(16),
        "OMP_NUM_THREADS": "1",
    }
    env.pop("RAY_ADDRESS", None)
    head_log = (tmp_path / "head.log").open("w")
    head = subprocess.Popen(
        [
            str(BIN / "ray"),
            "start",
            "--head",
            "--block",
            "--num-cpus=2",
            "--dashboard-host=127.0.0.1",
            f"--port={gcs}",
            f"--dashboard-port={dash}",
            f"--ray-client-server-port={client}",
            f"--dashboard-agent-listen-port={agent_http}",
            f"--dashboard-agent-grpc-port={agent_grpc}",
            f"--metrics-export-port={metrics}",
            f"--runtime-env-agent-port={rt_env}",
            f"--temp-dir={ray_tmp}",
            "--disable-usage-stats",
        ],
        cwd=REPO,
        env=env,
        stdout=head_log,
        stderr=subprocess.STDOUT,
    )
    address = f"http://127.0.0.1:{dash}"
    storage = tmp_path / "storage"
    timings = {}
    try:
        t0 = time.monotonic()
        wait_until(
            lambda: _ray("job", "list", "--address", address, env=env).returncode == 0,
            timeout=180,
            every=3,
            what="the head's job server",
        )
        timings["head_up_s"] = time.monotonic() - t0
        assert _listen_hosts(dash) == {"127.0.0.1"}  # Dashboard on loopback only.
        # Without the token the job server answers 401.
        no_token = {
            k: v for k, v in env.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_MODE")
        }
        no_token["HOME"] = str(tmp_path)  # No ~/.ray/auth_token to fall back on.
        refused = _ray("job", "list", "--address", address, env=no_token)
        assert refused.returncode != 0
        assert "authentication token" in (refused.stdout + refused.stderr).lower()
        # A sweep that joins the head without the token ends with a clear error
        # (Ray's own connect gives up after ~20 s with no word of the token).
        no_token_sweep = subprocess.run(
            [str(BIN / "rsp-rllib"), "sweep", "paper_grid", "--smoke", "--algos",
             "mappo", "--address", f"127.0.0.1:{gcs}", "--storage",
             str(tmp_path / "refused")],
            cwd=REPO, env=no_token, capture_output=True, text=True, timeout=300,
            check=False,
        )  # fmt: skip
        assert no_token_sweep.returncode == 2, no_token_sweep.stderr[-3000:]
        assert "could not join the Ray cluster" in no_token_sweep.stderr
        assert "RAY_AUTH_TOKEN" in no_token_sweep.stderr

        t0 = time.monotonic()
        job = _ray(
            "job",
            "submit",
            "--address",
            address,
            "--working-dir",
            ".",
            "--",
            "rsp-rllib",
            "sweep",
            "ablation",
            "--smoke",
            "--name",
            "job",
            "--algos",
            "mappo",
            "mappo-rsp",
            "--seeds",
            "1",
            "--storage",
            str(storage),
            env=env,
            timeout=900,
        )
        timings["job_s"] = time.monotonic() - t0
        out = job.stdout + job.stderr
        assert job.returncode == 0, out[-4000:]
        # The job's own output streamed back: Tune's table and the sweep's lines.
        assert "Connected to Ray cluster" in out
        assert "Trial name" in out
        assert "[sweep] job: 2/2 trials complete, 4 rows" in out
        assert "succeeded" in out
    finally:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=90)
        finally:
            head_log.close()
            leftovers = kill_ray(ray_tmp, grace=30)
    assert not leftovers, f"processes left after stopping the head: {leftovers}"
    assert not ray_processes(ray_tmp)
    print(f"timings: {timings}")

    df = read_results(str(storage / "rsp_results"))
    assert sorted(df["run"].unique()) == ["mappo", "mappo-rsp"]
    assert len(df) == 4 and df["trial_complete"].all()
    assert df.groupby("trial_id")["eval_episode_return_mean"].last().notna().all()
