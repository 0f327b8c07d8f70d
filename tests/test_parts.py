"""The parts store (``chip.pipeline.parts``, issue 28 §4): split / join / verify / parts_of and bfloat16 storage."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from chip.pipeline import parts
from chip.pipeline.parts import PartsError
from chip.utils.checkpoint import load_checkpoint, save_checkpoint

P = 4096  # part size of the tests


def one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert "\n" not in msg and msg, msg
    return msg


def three_parts(tmp_path: Path, tail: int = 123) -> tuple[Path, bytes]:
    """A file of 2·P + tail bytes split into ``tmp_path/store``; (index, its bytes)."""
    data = torch.randint(0, 256, (2 * P + tail,), generator=torch.Generator().manual_seed(0), dtype=torch.uint8)
    src = tmp_path / "prior.pt"
    src.write_bytes(data.numpy().tobytes())
    return parts.split(src, tmp_path / "store", part_bytes=P), src.read_bytes()


def edit_index(index: Path, **changes) -> None:
    doc = json.loads(index.read_text())
    for key, value in changes.items():
        if key.startswith("part1_"):
            doc["parts"][1][key[len("part1_") :]] = value
        else:
            doc[key] = value
    index.write_text(json.dumps(doc))


def refused(index: Path, dest: Path) -> str:
    """The one-line refusal of ``verify`` and ``join`` (the same), with nothing written to ``dest``."""
    with pytest.raises(PartsError) as e:
        parts.verify(index)
    with pytest.raises(PartsError) as e2:
        parts.join(index, dest)
    assert one_line(e) == one_line(e2) and not dest.exists()
    return str(e.value)


def test_split_join_round_trip_of_a_real_checkpoint(tmp_path):
    state = {"w": torch.randn(64, 40), "b": torch.randn(40), "count": torch.tensor(7), "names": ["a", "b"]}
    src = save_checkpoint(tmp_path / "model_3.pt", state, {"x": 1}, "chip.stage2", 3)
    index = parts.split(src, tmp_path / "store", part_bytes=P)
    assert index == tmp_path / "store" / "model_3.pt.parts.json"
    n = -(-src.stat().st_size // P)
    assert n >= 3 and len(parts.parts_of(index)) == n
    parts.verify(index)
    out = parts.join(index, tmp_path / "back" / "model_3.pt")
    assert out.read_bytes() == src.read_bytes()
    ckpt = load_checkpoint(out, "chip.stage2")
    assert torch.equal(ckpt["w"], state["w"]) and int(ckpt["count"]) == 7 and ckpt["iteration"] == 3
    (tmp_path / "back2").mkdir()
    assert parts.join(index, tmp_path / "back2") == tmp_path / "back2" / "model_3.pt"  # a directory: dest/<name>
    assert not list((tmp_path / "store").glob(".*.tmp"))  # atomic writes left no temp file


def test_three_part_split_has_the_expected_part_sizes_and_index(tmp_path):
    index, data = three_parts(tmp_path)
    doc = json.loads(index.read_text())
    assert [p["name"] for p in doc["parts"]] == ["prior.pt.part000", "prior.pt.part001", "prior.pt.part002"]
    assert [p["size"] for p in doc["parts"]] == [P, P, 123]
    assert [(index.parent / p["name"]).stat().st_size for p in doc["parts"]] == [P, P, 123]
    assert (doc["schema_version"], doc["name"], doc["size"]) == (1, "prior.pt", 2 * P + 123)
    import hashlib

    assert doc["sha256"] == hashlib.sha256(data).hexdigest()
    assert doc["parts"][1]["sha256"] == hashlib.sha256(data[P : 2 * P]).hexdigest()


def test_parts_of_lists_exactly_the_parts(tmp_path):
    index, _ = three_parts(tmp_path)
    (index.parent / "other.bin").write_bytes(b"x")
    assert parts.parts_of(index) == [index.parent / f"prior.pt.part{i:03d}" for i in range(3)]
    assert sorted(p.name for p in index.parent.iterdir()) == sorted(
        [index.name, "other.bin", *(p.name for p in parts.parts_of(index))]
    )


def test_a_shorter_resplit_removes_the_stale_parts(tmp_path):
    index, data = three_parts(tmp_path)
    index = parts.split(tmp_path / "prior.pt", index.parent, part_bytes=2 * P)
    assert sorted(p.name for p in index.parent.glob("prior.pt.part[0-9]*")) == ["prior.pt.part000", "prior.pt.part001"]
    assert parts.join(index, tmp_path / "j.pt").read_bytes() == data


def test_a_missing_part_is_refused_naming_it(tmp_path):
    index, _ = three_parts(tmp_path)
    (index.parent / "prior.pt.part002").unlink()
    msg = refused(index, tmp_path / "out.pt")
    assert msg == f"{index.parent / 'prior.pt.part002'}: missing (3 parts in prior.pt.parts.json)"


def test_a_truncated_part_is_refused_naming_it(tmp_path):
    index, _ = three_parts(tmp_path)
    part = index.parent / "prior.pt.part001"
    part.write_bytes(part.read_bytes()[:-10])
    msg = refused(index, tmp_path / "out.pt")
    assert msg.startswith(f"{part}: {P - 10} bytes, not the recorded {P} (part 2 of 3"), msg


def test_a_flipped_byte_is_refused_naming_the_part(tmp_path):
    index, _ = three_parts(tmp_path)
    part = index.parent / "prior.pt.part001"
    b = bytearray(part.read_bytes())
    b[100] ^= 0x01
    part.write_bytes(bytes(b))
    msg = refused(index, tmp_path / "out.pt")
    assert msg.startswith(f"{part}: sha256 ") and " is not the recorded " in msg, msg


def test_a_wrong_whole_hash_is_refused_naming_the_field(tmp_path):
    index, _ = three_parts(tmp_path)
    edit_index(index, sha256="0" * 64)
    msg = refused(index, tmp_path / "out.pt")
    assert msg.startswith(f"{index}: field 'sha256': the joined parts hash to "), msg


def test_a_part_outside_the_store_is_refused_naming_the_field(tmp_path):
    index, data = three_parts(tmp_path)
    (tmp_path / "x").write_bytes(data[P : 2 * P])  # a file that would pass every other check
    edit_index(index, part1_name="../x")
    msg = refused(index, tmp_path / "out.pt")
    assert msg == f"{index}: field 'parts[1].name' is '../x', not a flat file name"


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"schema_version": 2}, "'schema_version' is 2, expected 1"),
        ({"part1_size": -5}, "'parts[1].size' is -5, not a byte count"),
        ({"size": -1}, "'size' is -1"),
        ({"part1_name": "a/b"}, "'parts[1].name' is 'a/b', not a flat"),
        ({"name": ".."}, "'name' is '..', not a flat"),
        ({"part1_sha256": "xyz"}, "'parts[1].sha256' is 'xyz', not a sha256"),
        ({"part1_name": "prior.pt.part000"}, "'parts[1].name' is 'prior.pt.part000', named twice"),
    ],
)
def test_a_bad_index_is_refused_naming_the_field(tmp_path, changes, field):
    index, _ = three_parts(tmp_path)
    edit_index(index, **changes)
    msg = refused(index, tmp_path / "out.pt")
    assert msg.startswith(f"{index}: field {field}"), msg


def test_an_unreadable_index_is_refused_in_one_line(tmp_path):
    index, _ = three_parts(tmp_path)
    index.write_text('{"schema_version": 1, "parts": [')
    assert refused(index, tmp_path / "out.pt").startswith(f"{index}: unreadable index (JSONDecodeError: ")
    index.unlink()
    assert refused(index, tmp_path / "out.pt") == f"{index}: index missing"


# ------------------------------------------------------------------------------------------- bfloat16
def tiny_stage2():
    from chip.context.schema import ContextSchema
    from chip.models.prior import InteractionPrior, PriorConfig
    from chip.models.student import StudentConfig, VQStudent
    from chip.models.vq import VQConfig

    torch.manual_seed(0)
    student = VQStudent(
        StudentConfig(obs_dim=12, prop_dim=7, encoder_hidden=(16,), decoder_hidden=(16,), vq=VQConfig(n_codes=8, dim=4))
    )
    schema = ContextSchema(names=("height", "human_goal"))
    prior = InteractionPrior(
        PriorConfig(prop_dim=7, history=2, n_codes=8, d_model=16, n_layers=1, n_heads=2, d_ff=32, tokenizer_hidden=16),
        schema,
    )
    student.train()
    student(3.0 + 0.1 * torch.randn(64, 12), 2.0 + torch.randn(64, 7))  # codebook init, normalisers, EMA counts
    prior.train()
    prior(torch.randn(64, 2, 7), {"height": torch.randn(64, 16, 16)}, torch.ones(64, 2, dtype=torch.bool))
    return student.eval(), prior.eval(), schema


def test_bfloat16_round_trip_keeps_integer_buffers_exact_and_floats_within_bf16_precision():
    student, prior, _ = tiny_stage2()
    for model in (student, prior):
        sd = model.state_dict()
        back = parts.to_float32(parts.to_bfloat16(sd))
        ints = [k for k, v in sd.items() if torch.is_tensor(v) and not v.is_floating_point()]
        assert ints  # the normalisers' counts (long), the quantiser's ``initialized`` (bool)
        for k, v in sd.items():
            if not torch.is_tensor(v):
                assert back[k] == v  # e.g. the tokenizer's schema (extra state)
            elif not v.is_floating_point():
                assert back[k].dtype == v.dtype and torch.equal(back[k], v), k
            elif k.endswith(parts.KEEP_FLOAT32):
                assert torch.equal(back[k], v), k  # the normalisers' statistics stay float32
            else:
                assert parts.to_bfloat16(sd)[k].dtype == torch.bfloat16 and back[k].dtype == torch.float32, k
                assert ((back[k] - v).abs() <= 2**-8 * v.abs()).all(), k
    assert float(student.state_dict()["prop_norm._mean"].abs().max()) > 1  # a statistic worth keeping


def test_stage2_bf16_checkpoint_drops_the_optimizer_and_stage3_loads_it(tmp_path):
    from chip.policies.skill import load_stage2_models

    student, prior, schema = tiny_stage2()
    state = {
        "student_state_dict": student.state_dict(),
        "prior_state_dict": prior.state_dict(),
        "bps_state_dict": {"points": torch.randn(512, 3)},
        "context_schema": schema.to_dict(),
        "student_config": {**student.cfg.to_dict(), "encoder_hidden": [16], "decoder_hidden": [16]},
        "prior_config": prior.cfg.to_dict(),
        "teachers": ["t"],
        "text_trained": False,
        "optimizer_state_dict": {"state": {0: {"exp_avg": torch.randn(1000)}}, "param_groups": []},
    }
    f32 = save_checkpoint(tmp_path / "model_5.pt", state, {"a": 1}, "chip.stage2", 5)
    ckpt = load_checkpoint(f32, "chip.stage2")
    bf16 = parts.save_stage2_bf16(ckpt, tmp_path / "bf16.pt")
    raw = load_checkpoint(bf16, "chip.stage2")  # Stage III's own load: kind and content hash
    assert raw["weights_dtype"] == "bfloat16" and "optimizer_state_dict" not in raw and raw["iteration"] == 5
    assert raw["prior_state_dict"]["head.1.weight"].dtype == torch.bfloat16
    back = parts.load_stage2_bf16(bf16)
    assert back["prior_state_dict"]["head.1.weight"].dtype == torch.float32 and back["config"] == {"a": 1}
    for ck in (raw, back):  # Stage III's loader takes either (load_state_dict casts into float32 parameters)
        s2, p2, _, _ = load_stage2_models(ck, "cpu")
        assert s2.decoder[0].weight.dtype == torch.float32
        assert torch.equal(p2.head[1].weight, back["prior_state_dict"]["head.1.weight"])
    assert parts.load_stage2_bf16(f32)["prior_state_dict"]["head.1.weight"].dtype == torch.float32
    with pytest.raises(PartsError, match=r"field 'kind' is 'chip.stage1'"):
        parts.save_stage2_bf16({**ckpt, "kind": "chip.stage1"}, tmp_path / "x.pt")
