"""Local paths and URIs through pyarrow's filesystems (file:// stands in for s3://)."""

import pandas as pd
import pytest

from rsp_rllib.experiments.sweeps.dataset import COLUMNS, read_results, write_results
from rsp_rllib.experiments.sweeps.storage import (
    absolute,
    is_uri,
    join,
    read_text,
    write_text,
)


def test_paths_and_uris(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert absolute("rel") == str(tmp_path / "rel")
    assert absolute("s3://b/p") == "s3://b/p" and is_uri("gs://b")
    assert join("s3://b/p/", "x", "y.json") == "s3://b/p/x/y.json"
    assert join(str(tmp_path), "x") == str(tmp_path / "x")


@pytest.mark.parametrize("uri", [False, True])
def test_text_and_results_round_trip(tmp_path, uri):
    base = f"file://{tmp_path}" if uri else str(tmp_path)
    path = join(base, "deep", "plan.json")
    write_text(path, '{"a": 1}')
    assert read_text(path) == '{"a": 1}'
    with pytest.raises(FileNotFoundError):
        read_text(join(base, "missing.json"))
    row = dict.fromkeys(COLUMNS)
    row.update(trial_id="t", run="mappo", seed=0, iteration=1, trial_complete=True)
    write_results(pd.DataFrame([row], columns=COLUMNS), join(base, "res"), "s")
    df = read_results(join(base, "res"))
    assert list(df["sweep"]) == ["s"] and list(df["trial_id"]) == ["t"]
    # Nothing but the data file (no temp files left behind).
    files = [p for p in (tmp_path / "res").rglob("*") if p.is_file()]
    assert [p.name for p in files] == ["data.parquet"]
    if not uri:  # Readable as the umask allows (not mkstemp's private 0600).
        assert files[0].stat().st_mode & 0o044 == 0o044
