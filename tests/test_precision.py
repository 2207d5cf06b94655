"""Mixed precision: the flag reaches every net, what is kept stays float32, and checkpoints move
between precisions. Speed lives in `partaware bench --precision fp32 bf16`, equivalence in docs/results."""

import dataclasses
import json

import pytest
import torch
from torch import nn

from conftest import tiny_flags
from partaware.agents.ppo.trainer import Trainer
from partaware.bonus.rnd import RNDNet
from partaware.cli import main
from partaware.config import load_json
from partaware.nets import precision as precision_mod
from partaware.nets.precision import native_bf16, resolve_precision, use_precision

#: layers that run in float32 in every precision (nets/precision.py says why)
FP32_LAYERS = {"actor", "critic_ext", "critic_int"}


def _layer_dtypes(trainer: Trainer) -> dict[str, set[torch.dtype]]:
    """Run one training update and record the output dtype of every conv and linear layer of every net."""
    seen: dict[str, set[torch.dtype]] = {}
    handles = []
    nets = {"policy": trainer.policy, **trainer.bonus.modules()}
    for net_name, net in nets.items():
        for name, module in net.named_modules():
            if isinstance(module, (nn.Conv2d, nn.Linear)):

                def hook(mod, inputs, output, key=f"{net_name}.{name}"):
                    seen.setdefault(key, set()).add(output.dtype)

                handles.append(module.register_forward_hook(hook))
    try:
        trainer.train()
    finally:
        for handle in handles:
            handle.remove()
    return seen


def _is_fp32_layer(key: str) -> bool:
    net, _, name = key.partition(".")
    return (net == "policy" and name in FP32_LAYERS) or (net == "idm" and name.startswith("attention."))


@pytest.mark.parametrize(
    "bonus, extra",
    [("rnd", {}), ("part-rnd", {"idm_input": "gray84"}), ("soft-rnd", {"idm_input": "rgb160"}), ("icm", {})],
)
def test_bf16_reaches_every_conv_and_linear_of_every_net(tiny_cfg, fake_env_cls, bonus, extra):
    cfg = tiny_cfg(bonus=bonus, precision="bf16", total_steps=4 * 16, **extra)
    trainer = Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    seen = _layer_dtypes(trainer)
    assert seen, "no layer ran"
    nets = {key.partition(".")[0] for key in seen}
    assert "policy" in nets and len(nets) >= 2  # the bonus's nets ran too
    for key, dtypes in seen.items():
        want = torch.float32 if _is_fp32_layer(key) else torch.bfloat16
        assert dtypes == {want}, f"{key} ran in {dtypes}"


def test_fp32_runs_everything_in_float32(tiny_cfg, fake_env_cls):
    cfg = tiny_cfg(bonus="part-rnd", idm_input="gray84", precision="fp32", total_steps=4 * 16)
    seen = _layer_dtypes(Trainer(cfg, env=fake_env_cls(cfg.num_envs)))
    assert all(dtypes == {torch.float32} for dtypes in seen.values())


def test_bf16_keeps_weights_moments_statistics_and_rewards_in_float32(tiny_cfg, fake_env_cls):
    cfg = tiny_cfg(bonus="part-rnd", idm_input="gray84", precision="bf16", total_steps=4 * 16 * 2)
    trainer = Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    trainer.train()
    nets = [trainer.policy, *trainer.bonus.modules().values()]
    assert all(p.dtype == torch.float32 for net in nets for p in net.parameters())
    optimisers = [trainer.optimizer, trainer.bonus.optimizer, trainer.bonus.extra.optimizer]  # policy, RND, IDM
    moments = [v for opt in optimisers for state in opt.state.values() for v in state.values() if v.dim() > 0]
    assert moments and all(v.dtype == torch.float32 for v in moments)
    stats = [v for v in trainer.bonus.obs_norm.state_dict().values() if torch.is_tensor(v) and v.is_floating_point()]
    stats += [v for v in trainer.int_scaler.state_dict().values() if torch.is_tensor(v) and v.is_floating_point()]
    assert stats and all(v.dtype in (torch.float32, torch.float64) for v in stats)
    for tensor in (trainer.rollout.int_rewards, trainer.rollout.ext_values, trainer.rollout.int_values):
        assert tensor.dtype == torch.float32
    batch = trainer.compute_batch()
    assert batch.advantages.dtype == torch.float32 and batch.int_returns.dtype == torch.float32


@pytest.mark.parametrize("first, then", [("bf16", "fp32"), ("fp32", "bf16")])
def test_a_checkpoint_of_one_precision_resumes_in_the_other(tmp_path, first, then):
    run = tmp_path / "run"
    common = [*tiny_flags(game="SpriteMaze", bonus="part-rnd", idm_input="gray84"), "--run-dir", str(run)]
    assert main(["train", *common, "--total-steps", "64", "--precision", first]) == 0
    assert json.loads((run / "config.json").read_text())["precision"] == first
    assert main(["train", "--resume", str(run), "--total-steps", "128", "--precision", then]) == 0
    rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
    assert [r["global_step"] for r in rows] == [64, 128]
    saved = json.loads((run / "config.json").read_text())  # it says how the run last ran
    assert saved["precision"] == then and saved["total_steps"] == 128
    resumed = Trainer(dataclasses.replace(load_json(run / "config.json"), precision=then), resume=True)
    assert resumed.policy.precision == then and resumed.bonus.modules()["idm"].precision == then
    assert resumed.iteration == 2


def test_auto_picks_bf16_only_where_the_hardware_has_it(monkeypatch):
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: frozenset({"avx2", "amx_bf16"}))
    assert native_bf16("cpu")[0] and resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: frozenset({"avx2"}))
    native, why = native_bf16("cpu")
    assert not native and "emulated" in why
    assert resolve_precision("auto", "cpu") == "fp32"
    assert resolve_precision("fp32", "cpu") == "fp32"


def test_explicit_bf16_without_native_support_warns_and_still_runs(monkeypatch, capsys):
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: frozenset())
    assert resolve_precision("bf16", "cpu") == "bf16"
    assert "emulated" in capsys.readouterr().err


def test_config_json_records_the_resolved_choice(tiny_cfg, fake_env_cls, monkeypatch):
    monkeypatch.setattr(precision_mod, "_cpu_flags", lambda: frozenset())
    cfg = tiny_cfg(precision="auto", total_steps=4 * 16)
    trainer = Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    assert trainer.cfg.precision == "fp32"
    assert json.loads(open(f"{cfg.run_dir}/config.json").read()).get("precision") == "fp32"


def test_rnd_error_in_bf16_is_close_to_fp32_on_the_same_inputs():
    """A smoke check of the numbers, not the evidence (docs/results/bf16-equivalence has that)."""
    torch.manual_seed(0)
    target, predictor = RNDNet(), RNDNet(predictor=True)
    x = torch.randn(64, 1, 84, 84)
    with torch.no_grad():
        fp32 = (predictor(x) - target(x)).square().mean(1)
        use_precision(target, "bf16"), use_precision(predictor, "bf16")
        out_t, out_p = target(x), predictor(x)
        bf16 = (out_p - out_t).square().mean(1)
    assert out_t.dtype == torch.float32 and out_p.dtype == torch.float32  # the error is a float32 difference
    rel = ((bf16 - fp32).abs() / fp32).max().item()
    assert 0 < rel < 0.05  # bf16 did change the numbers, by little


def test_use_precision_refuses_an_unresolved_name():
    with pytest.raises(ValueError, match="resolved"):
        use_precision(nn.Linear(2, 2), "auto")
