"""Render LM-O-like training crops and train the correspondence network on a GPU machine lent for
minutes: one prepared script, in two steps.

    # 1. here, on the development machine (it reaches the package registry): what travels
    python scripts/gpu_train.py pack -o .gpu
    # 2. there (bare, no network, a copy of the working tree of at most 64 MiB): render and train
    python scripts/gpu_train.py run --pack .gpu --budget-min 10 -o $OUT

``pack`` gathers what the GPU machine lacks into one folder (ignored by git, carried with the
tree): Python 3.12 wheels of Mitsuba (pruned to the variants and data mirefine uses: the full
wheel alone is 62.6 MB of the 64 MiB that travel), Dr.Jit, trimesh, fast_simplification and the
EfficientNet-Lite code; the
target and distractor meshes gzipped; a subset of the background bank at 128 px. It refuses, and
says by how much, when the folder and the tracked tree together would not travel.

``run`` installs the wheels where Mitsuba is missing, renders with Mitsuba's ``cuda_ad_rgb``
variant where a one-crop probe works (else ``llvm_ad_rgb`` on the machine's cores: the CPU path),
one ``mirefine synth`` process per object, until its share of the budget is spent (synth writes
whole shards atomically, so stopping loses only the shards in flight), then fine-tunes the given
checkpoint on everything rendered with ``mirefine train --time-limit`` for the rest of the
budget, and writes ``OUT/model.pt``, ``OUT/train.json`` and ``OUT/gpu_train.json`` (the variant,
the probe's error if it failed, crops per object, steps, seconds per phase). The network stays
EfficientNet-Lite0: no larger encoder with ImageNet weights ships in a package either machine has
(timm's weights come from a hub the GPU machine cannot reach).
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from benchmarks.common import STAGE9_AUGMENT, STAGE9_LOOK  # noqa: E402  (the repository, run as a script)

TRAVEL_LIMIT_MIB = 64.0
#: Mitsuba's Python variants mirefine renders with; the wheel's others are dropped by ``pack``.
KEEP_VARIANTS = ("scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb")
#: Mitsuba data that only spectral variants read (the RGB variants never open them).
SPECTRAL_DATA = ("mitsuba/data/srgb.coeff", "mitsuba/data/sunsky/")
#: Mitsuba plugins kept (loaded by name when a scene asks for one): what mirefine's scenes, the
#: synthetic training scenes and Mitsuba's own defaults use, and a few alike; volumes, curves,
#: polarization, sun-sky, measured materials and other integrators are dropped.
KEEP_PLUGINS = ("aov", "area", "batch", "bitmap", "blackbody", "box", "constant", "cube", "d65", "depth", "diffuse",
                "direct", "disk", "envmap", "gaussian", "hdrfilm", "independent", "irregular", "ldsampler",
                "mask", "merge", "mesh_attribute", "multijitter", "null", "obj", "path", "perspective", "ply", "point", "principled",
                "rectangle", "regular", "sphere", "srgb", "stratified", "tent", "twosided", "uniform")
#: The packages the GPU machine lacks (its image has torch, numpy, scipy, OpenCV, tqdm, matplotlib); the
#: ImageNet weights package is not needed: run fine-tunes a checkpoint.
WHEELS = ("mitsuba", "drjit", "trimesh", "fast_simplification", "efficientnet-lite-pytorch")
#: Look of the crops and the fine-tuning's augmentation: stage 9's (benchmarks/common.py).
SYNTH_LOOK = shlex.split(STAGE9_LOOK)


def fail(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


# ----------------------------------------------------------------------------------- pack
def prune_mitsuba_wheel(src: Path, dst_dir: Path, keep=KEEP_VARIANTS) -> Path:
    """A copy of a Mitsuba wheel without the Python variants not in ``keep``, the plugins not in
    :data:`KEEP_PLUGINS` and the spectral-only data; its RECORD lists exactly the files it holds."""
    variants = ("scalar_", "llvm_", "cuda_")

    def dropped(name: str) -> bool:
        base = name.split("/")[-1]
        if name.startswith("mitsuba/plugins/") and base.endswith(".so"):
            return base[:-3] not in KEEP_PLUGINS
        if name.startswith("mitsuba/") and name.count("/") == 1 and base.startswith(variants) and ".cpython-" in base:
            return base.split(".")[0] not in keep
        return any(name == d or (d.endswith("/") and name.startswith(d)) for d in SPECTRAL_DATA)

    dst = Path(dst_dir) / Path(src).name
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zout:
        names = [n for n in zin.namelist() if not dropped(n)]
        record = next(n for n in names if n.endswith(".dist-info/RECORD"))
        for n in names:
            if n != record:
                zout.writestr(zin.getinfo(n), zin.read(n))
        kept = set(names)
        lines = [ln for ln in zin.read(record).decode().splitlines() if ln and ln.split(",")[0] in kept]
        zout.writestr(record, "\n".join(lines) + "\n")
    return dst


def download_wheels(dst: Path) -> list[Path]:
    """Python 3.12 manylinux wheels of :data:`WHEELS` at this environment's versions."""
    from importlib.metadata import version

    with tempfile.TemporaryDirectory() as tmp:
        pins = [f"{name}=={version(name)}" for name in WHEELS]
        cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "--python-version",
               "3.12", "--implementation", "cp", "-d", tmp] + \
              [a for n in (17, 24, 27, 28) for a in ("--platform", f"manylinux_2_{n}_x86_64")] + pins
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode:
            fail(f"pip download of {pins} failed:\n{done.stderr[-2000:]}")
        out = []
        for whl in sorted(Path(tmp).glob("*.whl")):
            if whl.name.startswith("mitsuba-"):
                out.append(prune_mitsuba_wheel(whl, dst))
            else:
                out.append(Path(shutil.copy(whl, dst / whl.name)))
        return out


def gzip_models(src: Path, dst: Path) -> int:
    """Every ``obj_*.ply`` of a BOP models folder gzipped into ``dst``, with models_info.json."""
    if not (src / "models_info.json").is_file():
        fail(f"{src}: not a BOP models folder (no models_info.json)")
    dst.mkdir(parents=True)
    shutil.copy(src / "models_info.json", dst / "models_info.json")
    plys = sorted(src.glob("obj_*.ply"))
    for ply in plys:
        with open(ply, "rb") as fin, gzip.open(dst / (ply.name + ".gz"), "wb", compresslevel=9) as fout:
            shutil.copyfileobj(fin, fout)
    return len(plys)


def bank_subset(src: Path, dst: Path, patches: int, size: int, seed: int = 0) -> int:
    """``patches`` random patches of a background bank, resized to ``size`` px, as a new bank."""
    import cv2
    import numpy as np

    from mirefine.synth.backgrounds import BackgroundBank

    bank = BackgroundBank.load(src)
    idx = np.random.default_rng(seed).choice(len(bank), size=min(patches, len(bank)), replace=False)
    images = np.stack([cv2.resize(bank.images[i], (size, size), interpolation=cv2.INTER_AREA) for i in sorted(idx)])
    np.savez_compressed(dst, images=images)
    return len(images)


def tracked_bytes() -> int:
    """The size of the files git tracks (the part of the working tree that always travels)."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, text=True).stdout.split("\0")
    return sum((REPO / f).stat().st_size for f in files if f and (REPO / f).is_file())


def cmd_pack(args) -> int:
    out = args.output
    if out.exists():
        if not args.overwrite:
            fail(f"{out} exists; pass --overwrite to replace it")
        shutil.rmtree(out)
    tmp = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))
    try:
        (tmp / "wheels").mkdir()
        wheels = [] if args.no_wheels else download_wheels(tmp / "wheels")
        n_models = gzip_models(args.models, tmp / "models")
        n_distractors = gzip_models(args.distractor_models, tmp / "distractors")
        n_bank = 0
        if not args.no_backgrounds:
            if not args.backgrounds.is_file():
                fail(f"background bank {args.backgrounds} not found: make it with `bash scripts/get_backgrounds.sh` "
                     "or pass --no-backgrounds (procedural tables and boxes)")
            n_bank = bank_subset(args.backgrounds, tmp / "backgrounds.npz", args.bank_patches, args.bank_size)
        size = sum(p.stat().st_size for p in tmp.rglob("*") if p.is_file())
        tree = tracked_bytes()
        total_mib = (size + tree) / 2 ** 20
        doc = {"wheels": [w.name for w in wheels], "models": n_models, "distractors": n_distractors,
               "background_patches": n_bank, "pack_mib": size / 2 ** 20, "tracked_tree_mib": tree / 2 ** 20,
               "travel_mib": total_mib, "limit_mib": args.limit_mib}
        if total_mib > args.limit_mib:
            fail(f"the pack ({size / 2 ** 20:.1f} MiB) and the tracked tree ({tree / 2 ** 20:.1f} MiB) make "
                 f"{total_mib:.1f} MiB, over the {args.limit_mib:g} MiB that travel to the GPU machine "
                 "(--limit-mib); pack fewer --bank-patches or leave the checkpoints out of the tree")
        (tmp / "pack.json").write_text(json.dumps(doc, indent=1) + "\n")
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    print(f"wrote {out}: {doc['pack_mib']:.1f} MiB ({len(wheels)} wheels, {n_models} + {n_distractors} meshes, "
          f"{n_bank} background patches); with the tracked tree {total_mib:.1f} of {args.limit_mib:g} MiB")
    return 0


# ------------------------------------------------------------------------------------ run
def python_env(pack: Path, site: Path) -> dict:
    """The environment for the child processes: the pack's wheels installed into ``site`` when
    this Python lacks Mitsuba, the repository on the path."""
    env = dict(os.environ)
    paths = [str(REPO)]
    probe = subprocess.run([sys.executable, "-c", "import mitsuba, drjit, trimesh"], capture_output=True)
    if probe.returncode:
        wheels = sorted((pack / "wheels").glob("*.whl"))
        if not wheels:
            fail(f"this Python lacks mitsuba/drjit/trimesh and {pack}/wheels holds no wheels (run `pack` without --no-wheels)")
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                        "--target", str(site)] + [str(w) for w in wheels], check=True)
        paths.insert(0, str(site))
    env["PYTHONPATH"] = os.pathsep.join(paths + [p for p in [env.get("PYTHONPATH")] if p])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def unpack_models(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy(src / "models_info.json", dst / "models_info.json")
    for gz in sorted(src.glob("*.ply.gz")):
        with gzip.open(gz, "rb") as fin, open(dst / gz.name[:-3], "wb") as fout:
            shutil.copyfileobj(fin, fout)
    return dst


def mirefine_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "mirefine.cli", *map(str, args)]


def probe_cuda(env: dict, models: Path, distractors: Path, work: Path, obj: int) -> str | None:
    """None when ``mirefine synth`` renders one crop with ``cuda_ad_rgb`` here, else why not."""
    cmd = mirefine_cmd("synth", "--models", models, "--obj-id", obj, "--count", 1, "--shard-size", 1, "--size", 32,
                       "--spp", 1, "--clutter", 0, "--distractor-models", distractors, "--distractor-faces", 200,
                       "-o", work / "probe", "--quiet")
    try:
        done = subprocess.run(cmd, env={**env, "MIREFINE_VARIANT": "cuda_ad_rgb"}, capture_output=True, text=True,
                              timeout=300)
    except subprocess.TimeoutExpired:
        return "the cuda_ad_rgb probe did not finish in 300 s"
    return None if done.returncode == 0 else (done.stderr or done.stdout)[-1500:]


def render(env: dict, args, models: Path, distractors: Path, work: Path, seconds: float, variant: str) -> dict:
    """One ``mirefine synth`` per object, all at once, stopped (SIGINT) after ``seconds``."""
    import numpy as np

    cores = os.cpu_count() or 1
    threads = 0 if variant == "cuda_ad_rgb" else max(1, cores // len(args.objects))
    procs, logs = {}, {}
    for o in args.objects:
        cmd = mirefine_cmd("synth", "--models", models, "--obj-id", o, "--count", args.crops_per_object,
                           "--shard-size", args.shard_size, "--size", args.size, *SYNTH_LOOK, "--distractor-models",
                           distractors, "--seed", args.seed, "-o", work / "synth" / f"obj{o}", "--quiet")
        if args.spp is not None:
            cmd[cmd.index("--spp") + 1] = str(args.spp)
        if args.clutter is not None:
            cmd[cmd.index("--clutter") + 1] = str(args.clutter)
        if (args.pack / "backgrounds.npz").is_file():
            cmd += ["--backgrounds", str(args.pack / "backgrounds.npz")]
        if threads:
            cmd += ["--threads", str(threads)]
        logs[o] = open(work / f"synth_obj{o}.log", "w")
        procs[o] = subprocess.Popen(cmd, env={**env, "MIREFINE_VARIANT": variant}, stdout=logs[o],
                                    stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.perf_counter() + seconds
    while time.perf_counter() < deadline and any(p.poll() is None for p in procs.values()):
        time.sleep(0.5)
    for p in procs.values():
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)
    for p in procs.values():
        try:
            p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    for fh in logs.values():
        fh.close()
    crops = {}
    for o in args.objects:
        n = 0
        for shard in sorted((work / "synth" / f"obj{o}").glob("shard_*.npz")):
            with np.load(shard) as d:
                n += len(d["mask"])
        crops[o] = n
    return crops


def cmd_run(args) -> int:
    t0 = time.perf_counter()
    budget = 60.0 * args.budget_min
    args.output.mkdir(parents=True, exist_ok=True)
    work = args.work or Path(tempfile.mkdtemp(prefix="mirefine-gpu-"))
    work.mkdir(parents=True, exist_ok=True)
    env = python_env(args.pack, work / "site")
    models = unpack_models(args.pack / "models", work / "models")
    distractors = unpack_models(args.pack / "distractors", work / "distractors")
    doc = {"budget_s": budget, "objects": args.objects, "init": str(args.init)}
    t_probe = time.perf_counter()
    why = probe_cuda(env, models, distractors, work, args.objects[0])
    variant = "cuda_ad_rgb" if why is None else "llvm_ad_rgb"
    doc.update(variant=variant, cuda_probe_error=why, setup_s=time.perf_counter() - t0,
               probe_s=time.perf_counter() - t_probe)
    print(f"rendering with {variant}" + ("" if why is None else f" (cuda_ad_rgb failed: {why.strip().splitlines()[-1]})"))
    render_s = max(0.0, args.render_share * budget - (time.perf_counter() - t0))
    t_render = time.perf_counter()
    crops = render(env, args, models, distractors, work, render_s, variant)
    doc.update(render_s=time.perf_counter() - t_render, crops=crops)
    print(f"rendered {sum(crops.values())} crops in {doc['render_s']:.0f} s: {crops}")
    folders = [work / "synth" / f"obj{o}" for o in args.objects if crops[o] > 0]
    if not folders:
        fail(f"no crops were rendered in {render_s:.0f} s; see {work}/synth_obj*.log")
    left = budget - (time.perf_counter() - t0) - args.margin_s
    if left <= 0:
        fail(f"no time left to train after rendering (budget {budget:.0f} s, margin {args.margin_s:.0f} s)")
    run_dir = work / "run"
    cmd = mirefine_cmd("train", "--data", *folders, "--init", args.init, "-o", run_dir, "--steps", args.max_steps,
                       "--batch-size", args.batch_size, "--lr", args.lr, *shlex.split(STAGE9_AUGMENT), "--checkpoint-every",
                       args.checkpoint_every, "--models", models, "--time-limit", f"{left / 60.0:.4f}", "--quiet")
    t_train = time.perf_counter()
    done = subprocess.run(cmd, env=env)
    if done.returncode:
        fail(f"training failed (exit {done.returncode})")
    summary = json.loads((run_dir / "train.json").read_text())
    doc.update(train_s=time.perf_counter() - t_train, steps_done=summary["steps_done"],
               val_nocs_mae=summary["val_nocs_mae"], train_device=summary["device"], total_s=time.perf_counter() - t0)
    for name in ("model.pt", "train.json", "loss.png"):
        if (run_dir / name).is_file():
            shutil.copy(run_dir / name, args.output / name)
    tmp = args.output / "gpu_train.json.tmp"
    tmp.write_text(json.dumps(doc, indent=1) + "\n")
    tmp.replace(args.output / "gpu_train.json")
    print(f"trained {doc['steps_done']} steps on {summary['device']} in {doc['train_s']:.0f} s; total "
          f"{doc['total_s']:.0f} s of {budget:.0f}; wrote {args.output}/model.pt")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="step", required=True)
    shared = REPO.parent / "shared" / "data"
    p = sub.add_parser("pack", help="gather what the GPU machine lacks into one folder (run here)")
    p.add_argument("-o", "--output", type=Path, default=REPO / ".gpu")
    p.add_argument("--models", type=Path, default=shared / "lmo" / "models")
    p.add_argument("--distractor-models", type=Path, default=shared / "lm_distractors" / "models")
    p.add_argument("--backgrounds", type=Path, default=REPO / "data" / "backgrounds.npz")
    p.add_argument("--no-backgrounds", action="store_true", help="pack no background bank")
    p.add_argument("--bank-patches", type=int, default=200)
    p.add_argument("--bank-size", type=int, default=128)
    p.add_argument("--no-wheels", action="store_true", help="no wheels (a machine that has mirefine's packages)")
    p.add_argument("--limit-mib", type=float, default=TRAVEL_LIMIT_MIB)
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_pack)
    r = sub.add_parser("run", help="render and train within a time budget (run on the GPU machine)")
    r.add_argument("--pack", type=Path, default=REPO / ".gpu")
    r.add_argument("-o", "--output", type=Path, required=True)
    r.add_argument("--budget-min", type=float, default=10.0)
    r.add_argument("--render-share", type=float, default=0.4, help="share of the budget spent rendering")
    r.add_argument("--margin-s", type=float, default=60.0,
                   help="seconds of the budget kept for the training process's start (imports, loading the crops) and the end")
    r.add_argument("--objects", type=int, nargs="+", default=[1, 5, 6, 8, 9, 10, 11, 12])
    r.add_argument("--crops-per-object", type=int, default=100000, help="upper bound; the budget decides")
    r.add_argument("--shard-size", type=int, default=25)
    r.add_argument("--size", type=int, default=128)
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the look's 32)")
    r.add_argument("--clutter", type=int, default=None, help="clutter models (default: the look's 7)")
    r.add_argument("--seed", type=int, default=20)
    r.add_argument("--init", type=Path, default=REPO / "checkpoints" / "lmo.pt")
    r.add_argument("--batch-size", type=int, default=64)
    r.add_argument("--lr", type=float, default=4e-4)
    r.add_argument("--max-steps", type=int, default=100000, help="upper bound; the time limit decides")
    r.add_argument("--checkpoint-every", type=int, default=250)
    r.add_argument("--work", type=Path, default=None, help="working folder (default: a new temporary one)")
    r.set_defaults(func=cmd_run)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
