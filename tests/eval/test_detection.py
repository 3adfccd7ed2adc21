"""mirefine.eval.detection: detected boxes against BOP's boxes."""
from mirefine.eval.detection import detection_box_iou


def test_box_iou_against_bop_boxes():
    # BOP bbox (x, y, w, h) covers pixels x..x+w-1, i.e. edges [x - 0.5, x + w - 0.5]
    assert detection_box_iou((9.5, 19.5, 39.5, 59.5), (10, 20, 30, 40)) == 1.0
    assert abs(detection_box_iou((9.5, 19.5, 24.5, 59.5), (10, 20, 30, 40)) - 0.5) < 1e-12
    assert abs(detection_box_iou((24.5, 19.5, 54.5, 59.5), (10, 20, 30, 40)) - 1 / 3) < 1e-12
    assert detection_box_iou((100, 100, 110, 110), (10, 20, 30, 40)) == 0.0
