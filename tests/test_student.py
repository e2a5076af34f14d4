"""Student model and offline trainer on the CPU: tiny widths, a few steps each."""

import csv
import json

import pytest
import torch

from ugt import UgtError, stack_versions
from ugt.config import validate
from ugt.student import (
    STATE_GROUPS,
    VISION_GROUPS,
    Block,
    StudentConfig,
    TorchEncoderStudent,
    UniGraspTransformer,
    build_model,
    copy_from_torch_encoder,
    load_checkpoint,
    synthetic_batches,
    train_student,
)

SMALL = dict(blocks=2, d_model=32, heads=4, ffn=64, head_dims=[64, 32])


def _obs(groups, b=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {k: torch.randn(b, d, generator=g) for k, d in groups.items()}


def test_shapes_and_parameter_counts():
    full = UniGraspTransformer()  # the authors' sizes, state setting
    assert full.count_parameters() == 19_308_056
    assert UniGraspTransformer(blocks=0).count_parameters() == 3_527_192
    for groups in (STATE_GROUPS, VISION_GROUPS):
        m = UniGraspTransformer(groups, blocks=1, d_model=32, heads=4, ffn=64, head_dims=(16,)).eval()
        assert m(_obs(groups)).shape == (5, 24)


def test_mlp_only_baseline_has_no_blocks():
    m = UniGraspTransformer(blocks=0, d_model=16, head_dims=(8,), position="learned").eval()
    assert len(m.blocks) == 0 and not any("blocks" in n for n, _ in m.named_parameters())
    obs = _obs(m.groups)
    expect = m.head((m.tokens(obs)).flatten(1))
    torch.testing.assert_close(m(obs), expect)


@pytest.mark.parametrize("norm_first", [False, True])
def test_block_matches_torch_encoder_layer(norm_first):
    torch.manual_seed(0)
    ref = torch.nn.TransformerEncoderLayer(32, 4, 64, 0.1, batch_first=True, norm_first=norm_first).eval()
    ours = Block(32, 4, 64, 0.1, norm_first).eval()
    sd = ref.state_dict()
    ours.load_state_dict({"qkv.weight": sd["self_attn.in_proj_weight"], "qkv.bias": sd["self_attn.in_proj_bias"],
                          "proj.weight": sd["self_attn.out_proj.weight"], "proj.bias": sd["self_attn.out_proj.bias"],
                          "fc1.weight": sd["linear1.weight"], "fc1.bias": sd["linear1.bias"],
                          "fc2.weight": sd["linear2.weight"], "fc2.bias": sd["linear2.bias"],
                          **{k: v for k, v in sd.items() if k.startswith("norm")}})
    x = torch.randn(7, 6, 32)
    torch.testing.assert_close(ours(x), ref(x), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("norm_first", [False, True])
@pytest.mark.parametrize("attention", ["sdpa", "broadcast"])
def test_model_matches_torch_encoder_model(norm_first, attention):
    torch.manual_seed(1)
    kw = dict(blocks=2, d_model=32, heads=4, ffn=64, head_dims=(64, 32), norm_first=norm_first)
    ref = TorchEncoderStudent(**kw).eval()
    ours = UniGraspTransformer(attention=attention, **kw).eval()
    assert ours.count_parameters() == ref.count_parameters()
    copy_from_torch_encoder(ours, ref)
    obs = _obs(STATE_GROUPS, b=9)
    with torch.no_grad():
        torch.testing.assert_close(ours(obs), ref(obs), atol=1e-5, rtol=1e-5)


def test_config_rejects_unknown_key_in_one_line():
    with pytest.raises(UgtError) as err:
        validate(StudentConfig, {"blocks": 2, "lerning_rate": 1e-3}, "cfg.yaml [student]")
    msg = str(err.value)
    assert "\n" not in msg and "lerning_rate" in msg and "cfg.yaml" in msg
    with pytest.raises(UgtError):
        validate(StudentConfig, {"d_model": 30, "heads": 4}, "cfg.yaml [student]")


def test_log_rows_count_the_seconds_spent_waiting_for_batches(tmp_path):
    """data_s is the host's wait for the batch stream per log window: a stream that sleeps 20 ms a batch shows
    at least 10 x 20 ms in each 10-step window, and never more than the window lasted."""
    import time

    cfg = StudentConfig(**SMALL, batch_size=8, steps=20, log_every=10, checkpoint_every=1000, device="cpu")

    def slow():
        for b in synthetic_batches(cfg.groups, cfg.batch_size, seed=1):
            time.sleep(0.02)
            yield b

    train_student(build_model(cfg), slow(), cfg, tmp_path, progress=False)
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == [10, 20]
    ends = [0.0] + [float(r["elapsed_s"]) for r in rows]
    for r, start, end in zip(rows, ends, ends[1:]):
        assert 0.2 <= float(r["data_s"]) <= end - start + 0.05, (r, start, end)


def test_training_lowers_the_loss(tmp_path, capsys):
    cfg = StudentConfig(**SMALL, dropout=0.0, lr=3e-3, batch_size=64, steps=60, log_every=10,
                        checkpoint_every=1000, warmup=5, schedule="cosine", device="cpu")
    model = build_model(cfg)
    out = train_student(model, synthetic_batches(cfg.groups, cfg.batch_size, seed=3), cfg, tmp_path, progress=False)
    assert f"{model.count_parameters():,} parameters" in capsys.readouterr().out
    with open(tmp_path / "log.csv") as f:
        rows = list(csv.DictReader(f))
    losses = [float(r["loss"]) for r in rows]
    assert len(rows) == 6 and losses[-1] < 0.6 * losses[0], losses
    summary = json.loads((tmp_path / "train.json").read_text())
    assert out["step"] == 60 and summary["parameters"] == out["parameters"] and summary["versions"] == stack_versions()
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck["step"] == 60 and ck["config"]["blocks"] == 2


class Crash(Exception):
    pass


def _crashing(stream, after):
    for i, b in enumerate(stream):
        if i == after:
            raise Crash  # a hard kill: no checkpoint beyond the last periodic one
        yield b


def test_kill_and_resume_continues_exactly(tmp_path):
    cfg = StudentConfig(**SMALL, batch_size=16, steps=10, log_every=1, checkpoint_every=4, device="cpu")
    data = lambda start: synthetic_batches(cfg.groups, cfg.batch_size, seed=1, start=start)  # noqa: E731

    torch.manual_seed(0)
    straight = build_model(cfg)
    train_student(straight, data, cfg, tmp_path / "a", progress=False)

    torch.manual_seed(0)
    with pytest.raises(Crash):
        train_student(build_model(cfg), lambda s: _crashing(data(s), 6), cfg, tmp_path / "b", progress=False)
    assert load_checkpoint(tmp_path / "b" / "checkpoint.pt")["step"] == 4
    resumed = build_model(cfg)  # fresh weights; the checkpoint must replace them
    out = train_student(resumed, data, cfg, tmp_path / "b", progress=False)
    assert out["resumed_from"] == 4 and out["step"] == 10
    for a, b in zip(straight.state_dict().values(), resumed.state_dict().values()):
        torch.testing.assert_close(a, b, atol=0, rtol=0)
    with open(tmp_path / "b" / "log.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == list(range(1, 11))

    with pytest.raises(UgtError, match="blocks"):
        train_student(build_model(cfg.model_copy(update={"blocks": 1})), data,
                      cfg.model_copy(update={"blocks": 1}), tmp_path / "b", progress=False)


def _ddp_worker(rank, world, port, out, cfg_json):
    import os

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    cfg = StudentConfig.model_validate_json(cfg_json)
    torch.manual_seed(rank)  # different initial weights: DDP must broadcast rank 0's
    model = build_model(cfg)
    data = synthetic_batches(cfg.groups, cfg.batch_size, seed=10 + rank)  # each rank its own shard
    train_student(model, data, cfg, out, progress=False)
    torch.save(model.state_dict(), f"{out}/rank{rank}.pt")
    torch.distributed.destroy_process_group()


def test_ddp_two_cpu_ranks_stay_in_sync(tmp_path):
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = StudentConfig(blocks=1, d_model=16, heads=2, ffn=32, head_dims=[16], batch_size=8, steps=3,
                        log_every=1, device="cpu")
    mp.spawn(_ddp_worker, args=(2, port, str(tmp_path), cfg.model_dump_json()), nprocs=2)
    a, b = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0)
    assert json.loads((tmp_path / "train.json").read_text())["world_size"] == 2
    assert load_checkpoint(tmp_path / "checkpoint.pt")["step"] == 3


def test_a_damaged_checkpoint_names_the_file_and_the_out_flag(tmp_path):
    cfg = StudentConfig(blocks=1, d_model=16, heads=2, ffn=32, head_dims=[16], batch_size=8, steps=2,
                        log_every=1, device="cpu")
    ck = tmp_path / "checkpoint.pt"
    ck.write_bytes(b"\x09garbage" * 300)
    with pytest.raises(UgtError) as e:
        load_checkpoint(ck)
    msg = str(e.value)
    assert msg.startswith(f"{ck}: not a readable student checkpoint") and "--out" in msg and "out_dir" not in msg
    assert "\n" not in msg
    log = tmp_path / "log.csv"
    with pytest.raises(UgtError, match=rf"{ck}: not a readable student checkpoint .*pass another --out"):
        train_student(build_model(cfg), synthetic_batches(cfg.groups, cfg.batch_size), cfg, tmp_path, progress=False)
    assert not log.exists()  # the run stopped before writing anything
    torch.save({"model": {}}, ck)  # a foreign dict: named, not a KeyError
    with pytest.raises(UgtError, match=rf"{ck}: this student checkpoint has no 'optimizer'.*--out"):
        train_student(build_model(cfg), synthetic_batches(cfg.groups, cfg.batch_size), cfg, tmp_path, progress=False)
    with pytest.raises(UgtError, match=rf"{tmp_path / 'none.pt'}: missing student checkpoint"):
        load_checkpoint(tmp_path / "none.pt")


def test_compile_mode_is_checked_and_resumable():
    from ugt.student.train import RESUMABLE_CHANGES

    assert StudentConfig(**SMALL, compile=True, compile_mode="reduce-overhead").compile_mode == "reduce-overhead"
    with pytest.raises(ValueError, match="compile_mode"):
        StudentConfig(**SMALL, compile_mode="fast")
    assert "compile_mode" in RESUMABLE_CHANGES  # a run resumed with CUDA graphs trains the same model


def test_distill_steps_and_epochs_from_the_command_line_replace_the_presets_length():
    from pathlib import Path

    from ugt.student.cli import student_config

    lease_yaml = str(Path(__file__).resolve().parents[1] / "configs" / "demo_lease.yaml")
    smoke = student_config("smoke")  # the smoke preset sets student.steps
    assert smoke.epochs is None and student_config("smoke", epochs=3).epochs == 3
    assert "steps" not in student_config("smoke", epochs=3).model_fields_set
    lease = student_config(lease_yaml, blocks=0)  # demo_lease sets student.epochs
    assert lease.epochs == 50 and lease.blocks == 0
    by_steps = student_config(lease_yaml, steps=10, blocks=0)
    assert (by_steps.steps, by_steps.epochs, by_steps.blocks) == (10, None, 0)
    assert student_config(lease_yaml, epochs=100, seed=2).model_dump(exclude={"epochs", "seed"}) == \
        lease.model_copy(update={"blocks": 12}).model_dump(exclude={"epochs", "seed"})
    with pytest.raises(UgtError, match="epochs"):
        student_config("smoke", epochs=-1)
