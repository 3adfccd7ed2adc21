"""scripts/gpu_train.py: the pruned Mitsuba wheel, the pack that travels to a GPU machine, and a
tiny run of the whole render-and-train step on the CPU (its CUDA probe fails here, so it renders
with llvm_ad_rgb)."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "scripts" / "gpu_train.py"


def _module():
    spec = importlib.util.spec_from_file_location("gpu_train", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_pruned_mitsuba_wheel_keeps_the_rgb_variants_and_the_used_plugins(tmp_path):
    gpu = _module()
    files = ["mitsuba/__init__.py", "mitsuba/libmitsuba.so", "mitsuba/llvm_ad_rgb.cpython-312-x86_64-linux-gnu.so",
             "mitsuba/cuda_ad_rgb.cpython-312-x86_64-linux-gnu.so", "mitsuba/scalar_rgb.cpython-312-x86_64-linux-gnu.so",
             "mitsuba/llvm_ad_spectral.cpython-312-x86_64-linux-gnu.so",
             "mitsuba/cuda_ad_mono_polarized.cpython-312-x86_64-linux-gnu.so", "mitsuba/mitsuba_ext.cpython-312-x86_64-linux-gnu.so",
             "mitsuba/plugins/path.so", "mitsuba/plugins/merge.so", "mitsuba/plugins/volpath.so",
             "mitsuba/plugins/sunsky.so", "mitsuba/data/srgb.coeff", "mitsuba/data/sunsky/a.bin", "mitsuba/data/ior/x.spd"]
    src = tmp_path / "mitsuba-3.9.1-cp312-cp312-manylinux_2_28_x86_64.whl"
    record = "mitsuba-3.9.1.dist-info/RECORD"
    with zipfile.ZipFile(src, "w") as z:
        for f in files:
            z.writestr(f, b"x")
        z.writestr(record, "\n".join(f"{f},sha256=abc,1" for f in files + [record]) + "\n")
    (tmp_path / "out").mkdir()
    dst = gpu.prune_mitsuba_wheel(src, tmp_path / "out")
    with zipfile.ZipFile(dst) as z:
        names = set(z.namelist())
        kept_record = {ln.split(",")[0] for ln in z.read(record).decode().splitlines()}
    expected = {"mitsuba/__init__.py", "mitsuba/libmitsuba.so", "mitsuba/llvm_ad_rgb.cpython-312-x86_64-linux-gnu.so",
                "mitsuba/cuda_ad_rgb.cpython-312-x86_64-linux-gnu.so", "mitsuba/scalar_rgb.cpython-312-x86_64-linux-gnu.so",
                "mitsuba/mitsuba_ext.cpython-312-x86_64-linux-gnu.so", "mitsuba/plugins/path.so",
                "mitsuba/plugins/merge.so", "mitsuba/data/ior/x.spd"}
    assert names == expected | {record} and kept_record == names


def test_pack_and_a_tiny_run_on_the_cpu(lmo_dir, distractors_dir, bank, tmp_path):
    """``pack`` (without wheels: this machine has the packages) gathers the meshes and a bank
    subset and accounts for what travels; ``run`` probes CUDA (none here), renders with
    llvm_ad_rgb until its share of the budget is spent, fine-tunes the bundled checkpoint for the
    rest of it and writes the model and the record."""
    pack = tmp_path / "pack"
    base = [sys.executable, str(SCRIPT), "pack", "-o", str(pack), "--models", str(lmo_dir / "models"),
            "--distractor-models", str(distractors_dir), "--backgrounds", str(bank), "--bank-patches", "4",
            "--no-wheels"]
    res = subprocess.run(base + ["--limit-mib", "1"], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 2 and "over the 1 MiB that travel to the GPU machine (--limit-mib)" in res.stderr
    assert not pack.exists()
    res = subprocess.run(base, capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stderr
    doc = json.loads((pack / "pack.json").read_text())
    assert doc["models"] == 8 and doc["distractors"] == 6 and doc["background_patches"] == 4
    assert doc["travel_mib"] == pytest.approx(doc["pack_mib"] + doc["tracked_tree_mib"]) and doc["travel_mib"] < 64
    assert len(list((pack / "models").glob("obj_*.ply.gz"))) == 8
    res = subprocess.run(base, capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 2 and "pass --overwrite" in res.stderr

    out = tmp_path / "out"
    res = subprocess.run([sys.executable, str(SCRIPT), "run", "--pack", str(pack), "-o", str(out), "--budget-min", "1.2",
                          "--render-share", "0.6", "--margin-s", "10", "--objects", "1", "--size", "32", "--spp", "1",
                          "--clutter", "0", "--shard-size", "1", "--batch-size", "2", "--checkpoint-every", "1000",
                          "--work", str(tmp_path / "work")], capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    rec = json.loads((out / "gpu_train.json").read_text())
    assert rec["variant"] == "llvm_ad_rgb" and "needs an NVIDIA GPU" in rec["cuda_probe_error"]
    assert rec["crops"]["1"] >= 1 and rec["steps_done"] >= 1 and rec["train_device"] == "cpu"
    from mirefine.nets.checkpoint import load_network

    net = load_network(out / "model.pt", obj_id=1)
    assert 1 in net.config.obj_ids
    train = json.loads((out / "train.json").read_text())
    assert train["stopped_by_time_limit"] and train["init_checkpoint"].endswith("lmo.pt")
