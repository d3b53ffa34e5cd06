"""A tiny real training run, its streaming export, and ONNX-step vs torch-sequence parity
(500 frames, free-running rollout) for it and for every shipped model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, shared_path

torch = pytest.importorskip("torch", reason="PyTorch is not installed: it comes with the train extra (make train or make test)")

from models import export, train  # noqa: E402
from models.data import load_dances, style_vector  # noqa: E402
from models.parity import rollout_parity  # noqa: E402


@pytest.fixture(scope="module")
def data_dir():
    return shared_path("data", "tang2018")


ARCH_FLAGS = {"cdhc": ["--channels", "16"], "lstm_mdn": ["--hidden", "24", "--mixtures", "4"]}


@pytest.fixture(scope="module", params=sorted(ARCH_FLAGS))
def tiny_run(request, tmp_path_factory, data_dir):
    run = tmp_path_factory.mktemp(f"run-{request.param}")
    args = ["--data", str(data_dir), "--arch", request.param, "--ids", "C_1,W_1", "--valid-ids", "C_6",
            "--max-seconds", "12", "--epochs", "2", "--steps-per-epoch", "2", "--window", "100",
            "--batch", "2", "--threads", "1", "--out", str(run), *ARCH_FLAGS[request.param]]
    assert train.main(args) == 0
    return run, args


@pytest.fixture(scope="module")
def valid_clip(data_dir):
    return load_dances(data_dir, "valid", ids=["W_24"], max_seconds=20)[0]  # 500 frames


def test_training_records_provenance_and_resumes(tiny_run):
    run, args = tiny_run
    meta = json.loads((run / "train_meta.json").read_text())
    assert meta["command"].startswith("python -m models.train") and "--ids C_1,W_1" in meta["command"]
    assert len(meta["data_hash"]) == 64 and meta["git_revision"]
    assert meta["epochs_done"] == 2 and all(np.isfinite(h["valid_loss"]) for h in meta["history"])
    assert len(meta["skeleton"]["lengths"]) == 20
    before = torch.load(run / "checkpoint.pt", weights_only=False)["epoch"]
    assert train.main(args[:args.index("--epochs") + 1] + ["3"] + args[args.index("--epochs") + 2:]
                      + ["--resume"]) == 0
    assert torch.load(run / "checkpoint.pt", weights_only=False)["epoch"] == before + 1


def test_export_step_graph_matches_torch_over_500_frames(tiny_run, valid_clip, tmp_path, data_dir):
    run, _ = tiny_run
    onnx_path = tmp_path / "tiny.onnx"
    assert export.main(["--run", str(run), "--out", str(onnx_path), "--data", str(data_dir)]) == 0
    meta = json.loads(onnx_path.with_suffix(".json").read_text())
    assert meta["fps"] == 25 and meta["mel"]["n_mels"] == 80 and len(meta["styles"]) == 4
    # every dilated layer's past / every LSTM layer's (h, c) is explicit state
    assert len(meta["state_shapes"]) == {"cdhc": 26, "lstm_mdn": 6}[meta["arch"]]
    assert set(meta["anchor_bank"]) == {"cha-cha", "waltz"}  # the styles it was trained on
    model, _ = export.load_checkpoint(export.checkpoint_path(onnx_path))
    d = valid_clip
    assert d.frames == 500
    for mode in ("bank", "generated"):
        error = rollout_parity(model, onnx_path, d.mel, d.beat, d.fired, style_vector(d.style), mode)
        assert error <= 1e-4, mode


def shipped_models():
    return sorted(p for p in (REPO / "models").glob("*.onnx") if not p.stem.endswith("_window"))


@pytest.mark.parametrize("onnx_path", shipped_models(), ids=lambda p: p.name)
def test_shipped_model_parity(onnx_path: Path, valid_clip):
    weights = export.checkpoint_path(onnx_path)
    assert weights.is_file(), f"{onnx_path.name} ships without its torch weights {weights.name}"
    model, _ = export.load_checkpoint(weights)
    d = valid_clip
    blend = 0.5 * style_vector("waltz") + 0.5 * style_vector("tango")
    for mode in ("bank", "generated"):
        assert rollout_parity(model, onnx_path, d.mel, d.beat, d.fired, blend, mode) <= 1e-4, mode


def test_styles_flag_trains_per_style_weights(tmp_path, data_dir):
    args = ["--data", str(data_dir), "--arch", "lstm_mdn", "--styles", "waltz", "--max-seconds", "4",
            "--epochs", "1", "--steps-per-epoch", "1", "--window", "50", "--batch", "2",
            "--threads", "1", "--hidden", "8", "--mixtures", "2", "--out", str(tmp_path)]
    assert train.main(args) == 0
    meta = json.loads((tmp_path / "train_meta.json").read_text())
    assert meta["trained_styles"] == ["waltz"] and all(i.startswith("W_") for i in meta["train_ids"])
    assert train.main([a if a != "waltz" else "polka" for a in args]) == 2


@pytest.mark.parametrize("tiny_run", ["lstm_mdn"], indirect=True)
def test_mdn_sampling_is_seeded_and_temperature_zero_is_the_mode(tiny_run, tmp_path, data_dir):
    from realtime.dance import BeatPhase, DanceRuntime
    run, _ = tiny_run
    onnx_path = tmp_path / "mdn.onnx"
    assert export.main(["--run", str(run), "--out", str(onnx_path), "--data", str(data_dir)]) == 0
    mel = np.random.default_rng(0).normal(-3, 2, (60, 80)).astype(np.float32)

    def dance(seed, temperature):
        runtime = DanceRuntime(onnx_path, anchor_mode="generated", seed=seed, temperature=temperature,
                               motion="generated")
        return np.stack([runtime.step(m, BeatPhase(k % 12 == 0, (k % 12) / 12, 0.48), "waltz")
                         for k, m in enumerate(mel)])

    assert np.array_equal(dance(0, 1.0), dance(0, 1.0))        # deterministic for a seed
    assert not np.allclose(dance(0, 1.0), dance(4, 1.0))       # seeds 0 and 4: same seed pose
    assert np.allclose(dance(0, 0.0), dance(4, 0.0), atol=1e-6)  # no noise at temperature 0
    with pytest.raises(ValueError, match="temperature"):
        DanceRuntime(onnx_path, temperature=3.0, motion="generated")
