import os
import stat

import pandas as pd

from rsp_rllib.experiments.files import atomic_write_bytes, atomic_write_parquet


def test_atomic_writes_replace_and_respect_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        target = tmp_path / "sub" / "a.bin"
        atomic_write_bytes(target, b"one")
        atomic_write_bytes(target, b"two")
        assert target.read_bytes() == b"two"
        assert stat.S_IMODE(target.stat().st_mode) == 0o644  # Not mkstemp's 0600.
        df = pd.DataFrame({"x": [1, 2]})
        atomic_write_parquet(df, tmp_path / "p.parquet")
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "p.parquet"), df)
        # No temporary file is left behind.
        assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == [
            "a.bin",
            "p.parquet",
        ]
    finally:
        os.umask(old)
