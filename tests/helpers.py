"""Helpers several test modules share: cameras on a ring, centred poses, perturbed poses, prediction
corruptions, a distractor object's candidates, decoded markers, autolabel fold records, tiny saved
networks."""
from __future__ import annotations

import numpy as np

from mirefine.core.geometry import Cameras, Intrinsics, look_at, rigid
from mirefine.core.rotations import perturb_rotation
from mirefine.synth.scenarios import Corruption


def ring_cameras(intrinsics, count, distance=350.0, seed=0):
    """``count`` cameras looking at the world origin from seeded random directions."""
    rng = np.random.default_rng(seed)
    eyes = rng.normal(size=(count, 3))
    eyes = distance * eyes / np.linalg.norm(eyes, axis=1, keepdims=True)
    w2c = np.stack([look_at(e, rng.normal(size=3) * 5.0, up=(0.0, 0.0, 1.0)) for e in eyes])
    if isinstance(intrinsics, Intrinsics):
        intrinsics = (intrinsics,) * count
    return Cameras(tuple(intrinsics), w2c)


def centred_pose(model, R=np.eye(3)):
    """Model-to-world pose putting the model's box centre at the origin, rotated by R."""
    return rigid(R, -R @ model.center)


def perturbed(gt, model, rng, angle=10.0, shift=10.0):
    """``gt`` rotated by ``angle`` degrees about the object's centre and moved by ``shift`` mm."""
    R = perturb_rotation(rng, angle)
    c = gt[:3, :3] @ model.center + gt[:3, 3]
    d = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = R @ gt[:3, :3]
    T[:3, 3] = R @ (gt[:3, 3] - c) + c + shift * d / np.linalg.norm(d)
    return T


MILD = Corruption(noise=1.0, smooth_noise=0.0, blobs=0, occlusion=0.0, mask_dilate=0, mask_erode=0)


#: Noisy predictions: per-view PnP is off by 60-770 mm ADD on these seeds (the ape: 102 mm).
HEAVY = Corruption(noise=10.0, smooth_noise=10.0, blobs=2, occlusion=0.25)


def distractor_candidates(sc, default_model, seed=0):
    """Per view a candidate where another object stands (a diameter away, turned), its NOCS
    scrambled: the joint PnP may take it, no render at any pose explains it."""
    from mirefine.core.geometry import Cameras
    from mirefine.core.rotations import axis_angle_to_matrix
    from mirefine.synth.scenarios import render_truth

    wrong = np.eye(4)
    wrong[:3, :3] = axis_angle_to_matrix(np.array([0.0, 2.5, 0.0]))
    c = default_model.center
    wrong[:3, 3] = c - wrong[:3, :3] @ c + np.array([1.0, 0.3, 0.0]) * default_model.diameter
    nocs, mask = render_truth(default_model, Cameras(tuple(sc.cameras.intrinsics), sc.cameras.world_to_camera @ wrong))
    rng = np.random.default_rng(seed)
    cands = []
    for n, m in zip(nocs, mask):
        n = n.copy()
        n[m] = n[m][rng.permutation(int(m.sum()))]
        cands.append((n, m))
    return wrong, cands


def decoded_markers(texture):
    """Ids of the ArUco markers OpenCV's detector reads in a (H, W, 3) float texture."""
    import cv2

    gray = (np.clip(texture.mean(axis=2), 0, 1) * 255).astype(np.uint8)
    gray = cv2.copyMakeBorder(cv2.resize(gray, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST),
                              20, 20, 20, 20, cv2.BORDER_CONSTANT, value=int(gray.max()))
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250))
    _, ids, _ = detector.detectMarkers(gray)
    return [] if ids is None else sorted(int(i) for i in ids.ravel())


def fold_row(frames, recall, dr4, dr4_det, pnp=0.0):
    return {"frames": frames, "recall": recall, "mask_iou": recall / 100, "PnP": pnp, "DR4": dr4,
            "PnP_detected": pnp, "DR4_detected": dr4_det, "nocs_err_mm": 9.0}


def autolabel_fold(split, labeled, evaluated, before, after):
    return {"label_split": split, "labeled_frames": labeled, "evaluated_frames": evaluated, "checkpoint": "c.pt",
            "seeds": [0, 1, 2], "runs": ["DR4"], "before": before, "after": after, "seconds": 5.0}


def save_tiny_net(path, seed: int, obj_ids=(1, 5), bins: int = 8):
    """A tiny random network for ``obj_ids`` saved as a ``model.pt`` at ``path``; its heads are
    scaled up so that networks of different seeds give clearly different bins."""
    from dataclasses import asdict

    import torch

    from mirefine.nets.dpod import NetConfig, build_network

    torch.manual_seed(seed)
    cfg = NetConfig(obj_ids=tuple(obj_ids), bins=bins, decoder_width=16, pretrained=False)
    net = build_network(cfg)
    with torch.no_grad():                     # untrained heads give near-uniform bins: make them differ
        net.head.weight.mul_(50.0)
    torch.save({"model": net.state_dict(), "net_config": asdict(cfg)}, path)
    return path


def photographed_group(model, views: int):
    """``(terms, crop_cameras, T_gt, start)``: ``views`` ring cameras whose photographs are the
    model's coloured render at its centred pose on a textured background, cropped for the image
    terms (:class:`mirefine.refine.image_terms.ImageTerms`, 128 px) around a start 4 degrees and
    4 mm off."""
    from types import SimpleNamespace

    import torch

    from mirefine.refine.image_terms import ImageTerms
    from mirefine.refine.photo import crop_photos
    from mirefine.render import MitsubaRenderer

    K = Intrinsics(520.0, 500.0, 160.0, 120.0, 320, 240)
    cams = ring_cameras(K, views, distance=420.0, seed=3)
    T_gt = centred_pose(model)
    rng = np.random.default_rng(1)
    with torch.no_grad():
        out = MitsubaRenderer(model, 320, 240, colors=True).render(torch.as_tensor(T_gt), cams)
    back = rng.uniform(0.3, 0.6, (views, 240, 320, 3)) * np.array([0.3, 0.6, 1.0])
    rgb = np.where(out.mask.numpy()[..., None] > 0.5, out.color.numpy(), back)
    group = [SimpleNamespace(rgb=rgb[k], intrinsics=K, world_to_camera=cams.world_to_camera[k]) for k in range(views)]
    start = perturbed(T_gt, model, np.random.default_rng(2), angle=4.0, shift=4.0)
    photos = crop_photos(group, [cams.world_to_camera[k] @ start for k in range(views)], model, 128, 0.5)
    terms = ImageTerms(MitsubaRenderer(model, 128, 128), model, photos)
    return terms, Cameras(photos.intrinsics, cams.world_to_camera), T_gt, start
