"""`make eval-sim`'s argument parsing: defaults, inference overrides, refusals."""

import importlib.util
from pathlib import Path

import pytest

from gr2jax.config import ConfigError

_PATH = Path(__file__).resolve().parents[2] / "experiments" / "eval_sim.py"
_spec = importlib.util.spec_from_file_location("eval_sim_cli", _PATH)
eval_sim = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(eval_sim)


def test_defaults_and_overrides():
    args = eval_sim.parse(["policy=gr2", "ckpt=runs/ft", "dtype=bfloat16", "attention=cudnn"])
    assert (args["dtype"], args["attention"], args["policy_batch"]) == ("bfloat16", "cudnn", 256)
    assert args["out"] == "runs/eval/gr2_ft_D_n8"  # the run's name: no two runs share an out
    step = eval_sim.parse(["ckpt=runs/ft/step_00000150", "variant=A"])  # ckpt= means gr2
    assert step["policy"] == "gr2" and step["out"] == "runs/eval/gr2_ft_step_00000150_A_n8"
    # `make eval-sim CKPT= ...` passes empty values: they keep the defaults
    args = eval_sim.parse(["policy=random", "ckpt=", "dtype=", "attention="])
    assert (args["ckpt"], args["dtype"], args["attention"]) == ("", "", "")
    assert eval_sim.parse([])["wall_contacts"] is False
    assert eval_sim.parse(["wall_contacts=true"])["wall_contacts"] is True


@pytest.mark.parametrize(
    "argv,match",
    [
        (["dtype=fp8"], "dtype='fp8'"),
        (["attention=flash"], "attention='flash'"),
        (["policy_batch=-1"], "policy_batch=-1"),
        (["policy=expert", "ckpt=runs/ft"], "ckpt: GR-2 options, but policy=expert"),
        (["policy=random", "dtype=bfloat16"], "dtype: GR-2 options, but policy=random"),
        (["policy=sac"], "expected one of"),
        (["n=0"], "must be >= 1"),
        (["variant=E"], "variant='E'; expected one of A, B, C, D"),
        (["wall_contacts=maybe"], "wall_contacts"),
        (["worlds=-1"], "worlds=-1 and max_seconds=0 must be >= 0"),
        (["max_seconds=-5"], "max_seconds=-5 must be >= 0"),
        (["n=8", "worlds=2", "record=3"], "record=3 must be <= worlds=2"),
    ],
)
def test_bad_values_are_refused_with_the_expected_ones(argv, match):
    with pytest.raises(ConfigError, match=match):
        eval_sim.parse(argv)


def test_policy_gr2_alone_is_the_shipped_checkpoint_or_asks_for_one(tmp_path, monkeypatch):
    from gr2jax import checkpoint

    shipped = checkpoint.SHIPPED_DIR / eval_sim.SHIPPED_POLICY
    assert eval_sim.parse(["policy=gr2"])["ckpt"] == str(shipped)
    monkeypatch.setattr(checkpoint, "SHIPPED_DIR", tmp_path)  # a checkout without it
    with pytest.raises(ConfigError, match="needs ckpt="):
        eval_sim.parse(["policy=gr2"])
