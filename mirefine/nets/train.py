"""Training the correspondence network on ``mirefine synth`` shards (``mirefine train``).

    mirefine train --data synth/obj1 synth/obj8 ... -o runs/lmo --steps 4000

Reproducible from its command (seeded initial weights, data order and augmentation); checkpoints
every ``checkpoint_every`` steps and resumes from the last one (an interrupted and resumed run
equals an uninterrupted one); progress bar; a loss plot; the final weights as ``model.pt``
(:mod:`mirefine.nets.checkpoint`). Runs on the CPU and uses a CUDA GPU when one is present.
Symmetric objects (models_info.json symmetries) are trained with a symmetry-aware NOCS loss: each
crop's loss is its smallest over the target's symmetric twins (:mod:`mirefine.nets.symmetry`).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from mirefine.core.errors import ConfigError, InputError
from mirefine.core.io import atomic_path, check_output_dir, make_dir
from mirefine.nets.augment import augment
from mirefine.nets.checkpoint import load_network, save_model
from mirefine.nets.crop_data import load_crops, validation_split
from mirefine.nets.dpod import NetConfig, build_network, decode_bins, network_loss


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run.

    Attributes:
        steps: optimizer steps.
        batch_size: crops per step.
        lr: AdamW learning rate (cosine decay to 5% of it).
        weight_decay: AdamW weight decay.
        bins: NOCS bins per axis of a new network.
        decoder_width: decoder channels of a new network.
        pretrained: start a new network from the ImageNet encoder.
        val_fraction: share of the crops held out for validation, by a stable per-crop key
            (:func:`mirefine.nets.crop_data.crop_split_keys`: the same crop validates in every run
            that holds it).
        checkpoint_every: steps between checkpoints (and validation).
        brightness: brightness jitter amplitude (augmentation).
        contrast: contrast jitter amplitude.
        saturation: saturation jitter amplitude.
        blur_prob: share of crops blurred. The path-traced crops carry a fine speckle on the
            objects (scanned vertex colours, bumpy normals) that camera images lack, and a network
            trained with little blur learns to need it.
        blur_sigma: range (low, high) of the blur's sigma in px.
        noise_std: std of the added Gaussian noise (images in [0, 1]).
        noise_prob: share of crops that get the noise (a network that always saw noise left holes in
            its masks on clean camera images).
        gamma: amplitude of a random gamma curve: each crop is raised to an exponent drawn
            log-uniformly from [1 / (1 + gamma), 1 + gamma] (0: none), as lighting and camera response
            change the contrast of the shading.
        cutouts: most random occluding rectangles per crop (they also leave the target mask).
        cutout_size: their largest side as a fraction of the crop.
        object_hue: most hue rotation (degrees) of the target's own pixels, drawn per crop (0: none;
            the object-look settings change the object only, see :mod:`mirefine.nets.augment`).
        object_saturation: amplitude of the target's saturation change: scaled by a factor drawn
            log-uniformly from [1 / (1 + a), 1 + a] (0: none).
        object_gain: amplitude of the per-channel gain of the target's pixels, within 1 +- a (0: none).
        object_blur_prob: share of crops whose object is smoothed from its own pixels (sigma 1-2.5 px),
            as the scans' speckle is not on the real surfaces.
        object_highlights: most white specular spots added on the object per crop.
        object_patches: most elliptic patches of a flat random colour painted on the object per crop
            (paint loss, labels, badly scanned regions).
        symmetry_aware: for objects with symmetries in models_info.json, a crop's NOCS loss is its
            smallest over the target's symmetric twins (:mod:`mirefine.nets.symmetry`).
        seed: seeds the new layers' weights, the data order and the augmentation.
    """

    steps: int = 4000
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    bins: int = 32
    decoder_width: int = 64
    pretrained: bool = True
    val_fraction: float = 0.05
    checkpoint_every: int = 200
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    blur_prob: float = 0.3
    blur_sigma: tuple = (0.5, 1.5)
    noise_std: float = 0.02
    noise_prob: float = 1.0
    gamma: float = 0.0
    cutouts: int = 2
    cutout_size: float = 0.35
    object_hue: float = 0.0
    object_saturation: float = 0.0
    object_gain: float = 0.0
    object_blur_prob: float = 0.0
    object_highlights: int = 0
    object_patches: int = 0
    symmetry_aware: bool = True
    seed: int = 0

    def __post_init__(self):
        def fail(name, problem):
            raise ConfigError("TrainConfig", name, problem, flag=FLAGS.get(name))

        for name in ("steps", "batch_size", "checkpoint_every", "bins"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                fail(name, f"must be a positive integer, got {v!r}")
        for name in ("lr", "weight_decay", "brightness", "contrast", "saturation"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name == "lr" and v == 0):
                fail(name, f"must be a number {'>' if name == 'lr' else '>='} 0, got {v!r}")
        if not 0.0 <= self.blur_prob <= 1.0:
            fail("blur_prob", f"must be in [0, 1], got {self.blur_prob!r}")
        if len(self.blur_sigma) != 2 or not 0.0 < self.blur_sigma[0] <= self.blur_sigma[1] <= 10.0:
            fail("blur_sigma", f"must be (low, high) with 0 < low <= high <= 10 px, got {self.blur_sigma!r}")
        if not 0.0 <= self.noise_std <= 1.0:
            fail("noise_std", f"must be in [0, 1], got {self.noise_std!r}")
        if not 0.0 <= self.noise_prob <= 1.0:
            fail("noise_prob", f"must be in [0, 1], got {self.noise_prob!r}")
        if not 0.0 <= self.gamma <= 2.0:
            fail("gamma", f"must be in [0, 2], got {self.gamma!r}")
        if not 0.0 <= self.object_hue <= 180.0:
            fail("object_hue", f"must be in [0, 180] degrees, got {self.object_hue!r}")
        if not 0.0 <= self.object_saturation <= 4.0:
            fail("object_saturation", f"must be in [0, 4], got {self.object_saturation!r}")
        if not 0.0 <= self.object_gain < 1.0:
            fail("object_gain", f"must be in [0, 1), got {self.object_gain!r}")
        if not 0.0 <= self.object_blur_prob <= 1.0:
            fail("object_blur_prob", f"must be in [0, 1], got {self.object_blur_prob!r}")
        for name in ("object_highlights", "object_patches"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                fail(name, f"must be a non-negative integer, got {v!r}")


#: The command-line spelling of TrainConfig's fields (``mirefine train``), for its error messages.
FLAGS = {name: "--" + name.replace("_", "-") for name in (
    "steps", "batch_size", "lr", "checkpoint_every", "seed", "blur_prob", "blur_sigma", "noise_std", "noise_prob",
    "gamma", "brightness", "contrast", "object_hue", "object_saturation", "object_gain", "object_blur_prob",
    "object_highlights", "object_patches")}

def train(folders, out_dir, config: TrainConfig = TrainConfig(), resume: bool = True, progress: bool = False,
          log=print, init_checkpoint=None, folder_weights=None, models_dir=None, time_limit_s: float | None = None) -> dict:
    """Train on the crops of ``folders``; writes checkpoint.pt, model.pt, train.json, loss.png.

    Args:
        init_checkpoint: a ``model.pt`` to start from (fine-tuning); its network settings (bins,
            decoder width, objects) are kept, and the crops' objects must be among its objects.
        folder_weights: one weight per folder; a batch draws a folder's crops with probability
            proportional to its weight (default: every crop equally likely).
        models_dir: a BOP models folder whose models_info.json gives the objects' symmetries
            (``config.symmetry_aware``; default: the folder each synth folder records).
        time_limit_s: stop after the step at which this run has trained this long (seconds),
            writing the checkpoint and the model as at the last step; the learning rate's cosine
            then follows whichever of the step count and the time runs out first, so a run on a
            fixed time budget (a GPU lent for minutes) still ends at the low learning rate.
    """
    import torch

    if time_limit_s is not None and not (math.isfinite(time_limit_s) and time_limit_s > 0):
        raise InputError(f"the training time limit (--time-limit) must be a positive number of minutes, got "
                         f"{time_limit_s / 60.0!r}")
    inputs = [*folders, models_dir, init_checkpoint]
    out_dir = check_output_dir(out_dir, "training output folder", inputs)      # made once the inputs have loaded
    data = load_crops(folders)
    obj_ids = tuple(sorted(int(o) for o in np.unique(data.obj_id)))
    twins = None
    if config.symmetry_aware:
        from mirefine.nets.symmetry import symmetry_maps_for, twin_targets

        maps = symmetry_maps_for(obj_ids, folders, models_dir)
        k_max = max(len(v) for v in maps.values())
        if k_max > 1:                                   # pad with the identity: a repeat changes no minimum
            twins = {o: np.concatenate([v, np.repeat(v[:1], k_max - len(v), 0)]) for o, v in maps.items()}
            log("symmetry-aware NOCS loss for objects " + ", ".join(f"{o} ({len(v)} twins)" for o, v in maps.items() if len(v) > 1))
    val_idx, train_idx = validation_split(data, config.val_fraction)
    probs = None
    if folder_weights is not None:
        w = np.asarray(folder_weights, dtype=np.float64)
        if len(w) != len(folders) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise InputError(f"folder_weights (--weights) must be {len(folders)} non-negative numbers (one per folder), got {list(folder_weights)}")
        counts = np.bincount(data.folder[train_idx], minlength=len(folders)).astype(np.float64)
        per_crop = np.where(counts > 0, w / np.maximum(counts, 1), 0.0)
        probs = per_crop[data.folder[train_idx]]
        probs = probs / probs.sum()
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if init_checkpoint is not None:
        net = load_network(init_checkpoint)
        from mirefine.nets.routing import is_routed, member_for

        if is_routed(net):                                # a routed checkpoint: its member for these objects
            net = member_for(net, obj_ids)
        net = net.to(device)
        missing = sorted(set(obj_ids) - set(net.config.obj_ids))
        if missing:
            raise InputError(f"{init_checkpoint}: serves objects {list(net.config.obj_ids)}; the crops also hold {missing}")
        obj_ids = tuple(net.config.obj_ids)
        log(f"fine-tuning {init_checkpoint} (objects {list(obj_ids)})")
    else:
        net_cfg = NetConfig(obj_ids=obj_ids, bins=config.bins, decoder_width=config.decoder_width,
                            pretrained=config.pretrained)
        with torch.random.fork_rng(devices=[]):         # the new layers' initial weights follow the seed
            torch.manual_seed(config.seed)
            net = build_network(net_cfg).to(device)
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    t0 = time.perf_counter()                  # set again where the steps start

    def progress_of(k: int) -> float:         # the share of the run done: steps, or time where limited
        done = min(k, config.steps) / config.steps
        if time_limit_s is not None:
            done = max(done, min(1.0, (time.perf_counter() - t0) / time_limit_s))
        return done

    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * progress_of(k))))
    make_dir(out_dir, "training output folder", inputs)
    ckpt = out_dir / "checkpoint.pt"
    history = {"step": [], "loss": [], "mask": [], "nocs": [], "val": []}
    step = 0
    if resume and ckpt.is_file():
        state = torch.load(ckpt, map_location=device, weights_only=False)
        def comparable(cfg: dict) -> dict:          # JSON form (tuples as lists), without the step count
            return {k: v for k, v in json.loads(json.dumps(cfg)).items() if k != "steps"}

        # settings added since the checkpoint was made count at their defaults
        same = comparable({**asdict(TrainConfig()), **state["config"]}) == comparable(asdict(config))
        if not same or tuple(state["obj_ids"]) != obj_ids:
            raise InputError(f"{ckpt}: made with other settings or objects; use another output folder or --no-resume")
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step, history = state["step"], state["history"]
        log(f"resuming from step {step}")
    gen = torch.Generator().manual_seed(config.seed * 1000003 + step)
    data_rng = np.random.default_rng([config.seed, step])
    if step and "rng" in state:                         # continue the streams: as if never interrupted
        gen.set_state(state["rng"]["augment"])
        data_rng.bit_generator.state = state["rng"]["batches"]

    def batch(idx):
        x = torch.as_tensor(data.rgb[idx]).permute(0, 3, 1, 2).float() / 255.0
        m = torch.as_tensor(data.mask[idx])
        n = torch.as_tensor(data.nocs[idx].astype(np.float32) / 65535.0)
        return x, m, n, data.obj_id[idx].tolist()

    def twin_maps(o):
        return None if twins is None else torch.as_tensor(np.stack([twins[int(k)] for k in o]))

    def validate() -> float:
        if len(val_idx) == 0:
            return float("nan")
        net.eval()
        errs = []
        with torch.no_grad():
            for s in range(0, len(val_idx), config.batch_size):
                x, m, n, o = batch(val_idx[s:s + config.batch_size])
                ml, nl = net(x.to(device), o)
                pred = decode_bins(nl).permute(0, 2, 3, 1).cpu()
                on = m & (torch.sigmoid(ml).cpu() > 0.5)
                if not on.any():
                    continue
                maps = twin_maps(o)
                if maps is None:
                    err = (pred - n).abs().mean(-1)                              # (B, S, S)
                else:                                                            # each crop's nearest twin
                    per_twin = (pred[:, None] - twin_targets(n, maps)).abs().mean(-1)   # (B, K, S, S)
                    best = (per_twin * on[:, None]).sum((2, 3)).argmin(1)
                    err = per_twin[torch.arange(len(best)), best]
                errs.append(float(err[on].mean()))
        net.train()
        return float(np.mean(errs)) if errs else float("nan")

    def save_checkpoint(done: int) -> None:
        with atomic_path(ckpt) as tmp:
            torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
                        "step": done, "history": history, "config": asdict(config), "obj_ids": list(obj_ids),
                        "rng": {"augment": gen.get_state(), "batches": data_rng.bit_generator.state}}, tmp)

    t0 = time.perf_counter()
    stopped_by_time = False
    done = step
    iterator = range(step, config.steps)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, initial=step, total=config.steps, desc="train", unit="step")
    net.train()
    for step in iterator:
        if probs is None:
            idx = data_rng.choice(train_idx, size=min(config.batch_size, len(train_idx)), replace=len(train_idx) < config.batch_size)
        else:
            idx = data_rng.choice(train_idx, size=config.batch_size, p=probs)
        x, m, n, o = batch(idx)
        x, m, n = augment(x, m, n, config, gen)
        ml, nl = net(x.to(device), o)
        maps = twin_maps(o)
        loss, parts = network_loss(ml, nl, m.to(device), n.to(device), nocs_maps=None if maps is None else maps.to(device))
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if not np.isfinite(float(loss.detach())):
            raise FloatingPointError(f"non-finite training loss at step {step}")
        history["step"].append(step + 1)
        history["loss"].append(float(loss.detach()))
        history["mask"].append(parts["mask"])
        history["nocs"].append(parts["nocs"])
        done = step + 1
        stopped_by_time = time_limit_s is not None and time.perf_counter() - t0 >= time_limit_s and done < config.steps
        if done % config.checkpoint_every == 0 or done == config.steps or stopped_by_time:
            history["val"].append([done, validate()])
            save_checkpoint(done)
        if stopped_by_time:
            log(f"time limit of {time_limit_s / 60.0:.3g} min reached at step {done} of {config.steps}")
            break
    elapsed = time.perf_counter() - t0
    save_model(net, out_dir / "model.pt")
    summary = {"crops": len(data), "train": int(len(train_idx)), "val": int(len(val_idx)), "obj_ids": list(obj_ids),
               "steps": config.steps, "steps_done": done, "time_limit_s": time_limit_s,
               "stopped_by_time_limit": stopped_by_time, "seconds_this_run": elapsed, "final_loss": history["loss"][-1] if history["loss"] else None,
               "val_nocs_mae": _finite_or_none(history["val"][-1][1]) if history["val"] else None, "config": asdict(config),
               "device": str(device), "init_checkpoint": None if init_checkpoint is None else str(init_checkpoint),
               "folders": [str(f) for f in folders], "folder_weights": None if folder_weights is None else list(folder_weights)}
    with atomic_path(out_dir / "train.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
    from mirefine.viz.plots import plot_lines

    if history["loss"]:
        plot_lines(out_dir / "loss.png", {"training loss": history["loss"], "NOCS bin CE": history["nocs"]}, "step",
                   f"training on {len(data)} crops of objects {list(obj_ids)}")
    log(f"trained {done} steps ({elapsed:.0f} s this run); final loss {summary['final_loss']:.3f}; "
        + (f"val NOCS MAE {summary['val_nocs_mae']:.4f}" if summary["val_nocs_mae"] is not None else
           f"no validation error ({len(val_idx)} crop(s) held out, none with a predicted mask on the object)")
        + f"; wrote {out_dir}/model.pt")
    return summary


def _finite_or_none(value):
    """A number for JSON: None (null) where it is NaN or inf, e.g. a validation error without validation crops."""
    return float(value) if value is not None and math.isfinite(value) else None
