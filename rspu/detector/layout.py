"""The network's input and output channel layout, shared by the runtime and training.

Input (N, C, S, S) float32 on a north-up road-plane grid: B, G, R scaled to [-0.5, 0.5];
the cell's offset from the pole foot east and north divided by the camera height (a point at
height h leans outward by about that times h); 1 where the grid sees the image, else 0.
Output (N, N_OUT, S/4, S/4): see the OUT_* indices.
"""

from __future__ import annotations

CLASSES = ("car", "van", "truck", "bus")
# typical heights (m) for projecting a detection's 3-D box into the image
CLASS_HEIGHT_M = {"car": 1.5, "van": 2.1, "truck": 3.1, "bus": 3.1}

IN_CH = 6
STRIDE = 4

OUT_HEAT = 0          # centre heatmap logit
OUT_CLS = slice(1, 5)  # class logits
OUT_OFF = slice(5, 7)  # sub-cell offset of the centre (cells, x right, y down), from the cell centre
OUT_SIZE = slice(7, 9)  # log length, log width (m)
OUT_YAW = slice(9, 11)  # sin 2a, cos 2a of the long axis, a clockwise from north
N_OUT = 11
# the dense-vote heads (models trained with ``--target votes``; rspu.detector.votes)
OUT_BODY = 11  # logit: this cell shows a vehicle's body
OUT_VOTE = slice(12, 14)  # displacement to that vehicle's footprint centre (m): radial / (1 + r/Hc), tangential
OUT_HEIGHT = 14  # that vehicle's height (m)
N_OUT_VOTES = 15
