"""motion/attached.py: the registration's exclusion grows from the hand mask over the surfaces
joined to it in depth (forearm, held object), never over the background or a separate object."""
from __future__ import annotations

import numpy as np

from egoloc.clip import Intrinsics
from egoloc.motion.attached import AttachedConfig, attached_region

H, W = 120, 160
K = Intrinsics(fx=140.0, fy=140.0, cx=(W - 1) / 2, cy=(H - 1) / 2)


def _desk():
    """A tilted desk plane: 0.5 m at the bottom row, 0.9 m at the top."""
    v = np.arange(H, dtype=np.float32)[:, None]
    return np.repeat(0.9 - 0.4 * v / (H - 1), W, axis=1)


def _scene():
    z = _desk()
    hand = np.zeros((H, W), bool)
    hand[40:55, 70:90] = True
    z[hand] = 0.55                                       # the hand, above the desk
    arm = np.zeros((H, W), bool)
    for k in range(55, H):                               # a forearm from the wrist to the bottom edge
        c = 80 + (k - 55) // 2
        arm[k, c - 6:c + 6] = True
    z[arm] = 0.55 - 0.1 * (np.nonzero(arm)[0] - 55) / (H - 55)   # nearer towards the wearer
    box = np.zeros((H, W), bool)
    box[45:60, 20:35] = True
    z[box] -= 0.08                                       # an object standing elsewhere on the desk
    return z, hand, arm, box


def test_the_forearm_joins_the_hand_and_nothing_else_does():
    z, hand, arm, box = _scene()
    out = attached_region(z, hand, K)
    assert out[hand].all()
    assert out[arm].mean() > 0.9
    assert not out[box].any()
    desk = ~(hand | arm | box)
    assert out[desk].mean() < 0.05        # the desk stays (a rim of a cell or two around the arm)


def test_two_hands_at_different_depths_each_keep_their_forearm():
    z, hand, arm, box = _scene()
    z2 = z.copy()
    other = np.zeros((H, W), bool)
    other[10:20, 120:140] = True
    z2[other] = 0.85                                     # a far hand near the top; it is not the near one
    out = attached_region(z2, hand | other, K)
    assert out[arm].mean() > 0.9 and out[other].all() and not out[box].any()


def test_a_palm_flat_on_the_desk_does_not_take_the_desk():
    z = _desk()
    hand = np.zeros((H, W), bool)
    hand[60:80, 60:90] = True                           # same depth as the desk: no step anywhere
    out = attached_region(z, hand, K)
    assert out.sum() <= hand.sum() * 1.5


def test_nothing_to_grow_over():
    z, hand, _, _ = _scene()
    assert attached_region(None, hand, K) is hand
    assert attached_region(z, None, K) is None
    np.testing.assert_array_equal(attached_region(z, hand, K, AttachedConfig(enabled=False)), hand)
    nan = np.full((H, W), np.nan, np.float32)
    np.testing.assert_array_equal(attached_region(nan, hand, K), hand)


def test_a_surface_receding_behind_the_hand_is_not_joined():
    """A surface that starts at the hand and recedes from it (the desk cut off between the
    forearm and the picture's border, here a board in front of a far wall) is the background the
    hand rests on, not the arm: the forearm comes towards the wearer, the board goes away."""
    z = np.full((H, W), 2.0, np.float32)                 # a far wall
    hand = np.zeros((H, W), bool)
    hand[50:65, 70:90] = True
    z[hand] = 0.55
    arm = np.zeros((H, W), bool)
    for k in range(65, H):                               # the forearm, nearer towards the bottom edge
        arm[k, 74:86] = True
    z[arm] = 0.55 - 0.1 * (np.nonzero(arm)[0] - 65) / (H - 65)
    board = np.zeros((H, W), bool)
    board[0:50, 72:88] = True                            # beyond the fingertips (a step) up and away, 0.6 -> 1 m
    z[board] = (0.6 + 0.4 * (49 - np.nonzero(board)[0]) / 49).astype(np.float32)
    out = attached_region(z, hand, K)
    assert out[arm].mean() > 0.9
    assert out[board].mean() < 0.2
    # the rule is what keeps it out: with no limit behind the hand the board joins
    assert attached_region(z, hand, K, AttachedConfig(behind_m=10.0))[board].mean() > 0.8


def test_a_piece_of_the_desk_at_the_hands_depth_is_not_joined():
    """A piece of the desk beside a hand resting on it, cut off by depth steps (here a slot with
    the floor seen through it) and standing in front of what surrounds it, passes every other
    test; it lies on the dominant plane, and a forearm does not."""
    z = _desk()
    hand = np.zeros((H, W), bool)
    hand[40:55, 70:90] = True
    z[hand] -= 0.03                                      # resting on the desk, 3 cm thick
    arm = np.zeros((H, W), bool)
    for k in range(55, H):
        c = 80 + (k - 55) // 2
        arm[k, c - 6:c + 6] = True
    z[arm] -= 0.05                                       # lying over the desk
    piece = np.zeros((H, W), bool)
    piece[32:62, 91:128] = True
    slot = np.zeros((H, W), bool)
    slot[30:64, 89:130] = True
    slot[32:62, 91:128] = False
    slot[40:55, 89:91] = False                           # the piece meets the hand's side
    z[slot] += 0.4                                       # the floor, through the slot
    out = attached_region(z, hand, K)
    assert out[arm].mean() > 0.9
    assert out[piece].mean() < 0.2
    assert attached_region(z, hand, K, AttachedConfig(min_height_m=0.0))[piece].mean() > 0.8
