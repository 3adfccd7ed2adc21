"""Detection recall against a BOP scene's boxes (evaluation only: reads scene_gt_info.json)."""
from __future__ import annotations

from mirefine.core.crop import box_iou


def detection_box_iou(box, bbox_obj) -> float:
    """IoU of a detected box ``(x0, y0, x1, y1)`` (pixel edges) and a BOP ``bbox_obj`` ``(x, y, w, h)``."""
    x, y, bw, bh = bbox_obj
    return box_iou(box, (x - 0.5, y - 0.5, x + bw - 0.5, y + bh - 0.5))


def detected_instances(scene, obj_id: int, records, iou_threshold: float = 0.5) -> set:
    """The im_ids whose detected box overlaps the object's ``bbox_obj`` with IoU >= ``iou_threshold``
    (needs scene_gt_info.json; for evaluation only)."""
    by_im = {r["im_id"]: r["box"] for r in records}
    return {im_id for im_id, g in scene.gt_of(obj_id).items()
            if by_im.get(im_id) is not None and g.bbox_obj is not None and detection_box_iou(by_im[im_id], g.bbox_obj) >= iou_threshold}


def detection_recall(scene, obj_id: int, records, iou_threshold: float = 0.5) -> float:
    """Share of the object's annotated instances whose ``bbox_obj`` a detected box overlaps with
    IoU >= ``iou_threshold`` (needs scene_gt_info.json; for evaluation only)."""
    gts = scene.gt_of(obj_id)
    return len(detected_instances(scene, obj_id, records, iou_threshold)) / max(len(gts), 1)
