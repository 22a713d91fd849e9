import subprocess
import sys

import rsp_rllib


def test_every_exported_name_exists():
    missing = [n for n in rsp_rllib.__all__ if not hasattr(rsp_rllib, n)]
    assert missing == []
    assert {
        "MAPPOConfig",
        "QMIXConfig",
        "RSPPolicyModule",
        "RSPRecurrentQModule",
    } <= set(rsp_rllib.__all__)


def test_import_has_no_side_effects():
    """Importing the package starts no Ray and leaves torch's thread count alone."""
    code = (
        "import torch; n = torch.get_num_threads(); import ray, rsp_rllib; "
        "assert not ray.is_initialized(); assert torch.get_num_threads() == n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
