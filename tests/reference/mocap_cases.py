"""Tiny hand-written mocap files whose joint positions are worked out by hand (below).

ASF case (``TINY_ASF`` + ``TINY_AMC``, CRLF line endings, an unknown ``:namespace`` keyword):
root, bone ``a`` (direction +y, length 2, axis 0, dof rx ry rz), child ``b`` (direction +x,
length 1, ``axis 0 0 90 XYZ``, dof rx). Frame 1: root T = (1, 2, 3), RY = 90; a: rx = 90,
rz = 90; b: rx = 90. In the y-up file frame (Ry(90): x -> -z, z -> x; Rx(90): y -> z,
z -> -y; Rz(90): x -> y, y -> -x):

* root at (1, 2, 3); G_root = Ry(90).
* a: M = Rz(90) Rx(90) (x first): (0, 2, 0) -Rx-> (0, 0, 2) -Rz-> (0, 0, 2) -Ry-> (2, 0, 0);
  end a = (3, 2, 3). (Applying z first would give (0, 0, 2) instead.)
* b: C = Rz(90), so C Rx(90) C^-1 is a 90 degree turn about C e_x = e_y: Ry(90).
  G_b = Ry(90) Rz(90) Rx(90) Ry(90): (1, 0, 0) -Ry-> (0, 0, -1) -Rx-> (0, 1, 0) -Rz-> (-1, 0, 0)
  -Ry-> (0, 0, 1); end b = (3, 2, 4).

World (x, -z, y) x 0.0254/0.45: root (1, -3, 2), a (3, -3, 2), b (3, -4, 2) (times the unit).

BVH case (``XYZ_BVH``, non-default channel orders, centimetres): Hips with
``Xposition Yposition Zposition Xrotation Yrotation Zrotation`` = (100, 50, 0, 90, 0, 90), so
R_hips = Rx(90) Ry(0) Rz(90) (BVH: listed order multiplies left to right, z applied first);
Chest at OFFSET (0, 10, 0) with ``Zrotation Xrotation Yrotation`` = (90, 90, 0): R_chest =
Rz(90) Rx(90); End Site (0, 20, 0).

* Chest joint: (0, 10, 0) -Rz-> (-10, 0, 0) -Rx-> (-10, 0, 0); at (90, 50, 0) cm.
  (Rz applied last would give (0, 0, 10) instead.)
* End: (0, 20, 0) -Rx(90)-> (0, 0, 20) -Rz(90)-> (0, 0, 20), then R_hips: -Rz-> (0, 0, 20)
  -Rx-> (0, -20, 0); at (90, 30, 0) cm.

World metres: Hips (1.0, 0, 0.5), Chest joint (0.9, 0, 0.5), Chest end (0.9, 0, 0.3).
"""

from __future__ import annotations

import numpy as np

_U = 2.54 / 100 / 0.45

TINY_ASF = "\r\n".join([
    "# hand-written test skeleton",
    ":version 1.10",
    ":name tiny",
    ":namespace some-tool",
    ":units",
    "  mass 1.0",
    "  length 0.45",
    "  angle deg",
    ":documentation",
    "   two bones",
    ":root",
    "   order TX TY TZ RX RY RZ",
    "   axis XYZ",
    "   position 0 0 0",
    "   orientation 0 0 0",
    ":bonedata",
    "  begin",
    "     id 1",
    "     name a",
    "     direction 0 1 0",
    "     length 2",
    "     axis 0 0 0  XYZ",
    "    dof rx ry rz",
    "    limits (-180.0 180.0)",
    "           (-180.0 180.0)",
    "           (-180.0 180.0)",
    "  end",
    "  begin",
    "     id 2",
    "     name b",
    "     direction 1 0 0",
    "     length 1",
    "     axis 0 0 90  XYZ",
    "    dof rx",
    "    limits (-10.0 170.0)",
    "  end",
    ":hierarchy",
    "  begin",
    "    root a",
    "    a b",
    "  end",
    "",
])

TINY_AMC = "\r\n".join([
    "#!OML:ASF tiny.asf",
    ":FULLY-SPECIFIED",
    ":DEGREES",
    "1",
    "root 1 2 3 0 90 0",
    "a 90 0 90",
    "b 90",
    "2",
    "root 0 0 0 0 0 0",
    "a 0 0 0",
    "b 0",
    "",
])

#: Expected world positions (metres) of root, a, b for frames 1 and 2 (rest: a up, b along +x).
TINY_EXPECTED = np.array([
    [[1.0, -3.0, 2.0], [3.0, -3.0, 2.0], [3.0, -4.0, 2.0]],
    [[0.0, 0.0, 0.0], [0.0, 0.0, 2.0], [1.0, 0.0, 2.0]],
]) * _U

XYZ_BVH = "\n".join([
    "HIERARCHY",
    "ROOT Hips",
    "{",
    "  OFFSET 0 0 0",
    "  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation",
    "  JOINT Chest",
    "  {",
    "    OFFSET 0 10 0",
    "    CHANNELS 3 Zrotation Xrotation Yrotation",
    "    End Site",
    "    {",
    "      OFFSET 0 20 0",
    "    }",
    "  }",
    "}",
    "MOTION",
    "Frames: 1",
    "Frame Time: 0.0333333",
    "100 50 0 90 0 90 90 90 0",
    "",
])

#: Expected world metres: bone ends (Hips, Chest) and starts (Hips, Chest joint).
XYZ_EXPECTED_ENDS = np.array([[1.0, 0.0, 0.5], [0.9, 0.0, 0.3]])
XYZ_EXPECTED_STARTS = np.array([[1.0, 0.0, 0.5], [0.9, 0.0, 0.5]])
