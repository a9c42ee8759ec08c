"""Box fusion the plain way: for each kept box, every candidate of its class whose shapely BEV
IoU with it is above the threshold, written as whichever of its four equivalent descriptions
(heading + n quarter turns, dx and dy swapped for odd n) has the heading nearest the kept
box's, then the score-weighted mean of those descriptions."""

import math

from . import iou as ref_iou


def angle_between(a, b):
    """|a - b| on the circle, in [0, pi]."""
    return abs(math.atan2(math.sin(a - b), math.cos(a - b)))


def nearest_description(box, heading):
    x, y, z, dx, dy, dz, h = map(float, box)
    options = [(h + n * math.pi / 2, (dy, dx) if n % 2 else (dx, dy)) for n in range(-4, 5)]
    h_best, (sx, sy) = min(options, key=lambda o: (angle_between(o[0], heading), abs(o[0] - heading)))
    # the heading as an offset from the kept one, so that the mean does not straddle +-pi
    offset = math.atan2(math.sin(h_best - heading), math.cos(h_best - heading))
    return [x, y, z, sx, sy, dz], offset


def fuse_suppressed(boxes, scores, labels, keep, iou_threshold):
    iou = ref_iou.bev_iou_matrix(boxes, boxes)
    out = []
    for k in keep:
        k = int(k)
        total, acc, acc_h = 0.0, [0.0] * 6, 0.0
        for j in range(len(boxes)):
            if int(labels[j]) != int(labels[k]) or (j != k and not iou[k, j] > iou_threshold):
                continue
            w = float(scores[j])
            values, offset = nearest_description(boxes[j], float(boxes[k][6]))
            acc = [a + w * v for a, v in zip(acc, values)]
            acc_h += w * offset
            total += w
        if total == 0:
            out.append([float(v) for v in boxes[k]])
            continue
        h = float(boxes[k][6]) + acc_h / total
        h = (h + math.pi) % (2 * math.pi) - math.pi
        out.append([a / total for a in acc] + [h])
    return out


def agreement(boxes, scores, labels, keep, iou_threshold, fused):
    """For each kept box: the score-weighted mean shapely 3D IoU of its cluster's members (the
    candidates fuse_suppressed averages) with its fused box, 1 when their scores sum to 0."""
    bev = ref_iou.bev_iou_matrix(boxes, boxes)
    out = []
    for r, k in enumerate(keep):
        k = int(k)
        members = [j for j in range(len(boxes))
                   if int(labels[j]) == int(labels[k]) and (j == k or bev[k, j] > iou_threshold)]
        iou = ref_iou.iou3d_matrix([fused[r]], [boxes[j] for j in members])[0]
        w = [float(scores[j]) for j in members]
        out.append(sum(a * b for a, b in zip(w, iou)) / sum(w) if sum(w) > 0 else 1.0)
    return out
