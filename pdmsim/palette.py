"""The fixed agent colours shared by the MuJoCo world, the videos and the plan plots.

Red is kept for problems: the plot's collision rings and the video's contact rings. So the
fourth colour, tab10's red, is replaced by near-black, and the hues after the tenth skip the
reds.
"""
from __future__ import annotations

import colorsys

_TAB10 = ((0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173),
          (0.15, 0.15, 0.15), (0.580, 0.404, 0.741), (0.549, 0.337, 0.294),
          (0.890, 0.467, 0.761), (0.498, 0.498, 0.498), (0.737, 0.741, 0.133),
          (0.090, 0.745, 0.812))
_RED_HUES = 0.06  # hues within this of pure red (0 or 1) are moved out of it


def agent_color(i: int, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The fixed colour of agent ``i`` as (r, g, b, a) in [0, 1].

    The first ten are matplotlib's tab10 with near-black for its red; after that hues step
    by the golden ratio (neighbouring indices stay distinguishable for any N), skipping the
    reds.
    """
    if i < len(_TAB10):
        r, g, b = _TAB10[i]
    else:
        hue = (i * 0.618033988749895) % 1.0
        if hue < _RED_HUES or hue > 1.0 - _RED_HUES:
            hue = (hue + 0.5) % 1.0
        r, g, b = colorsys.hsv_to_rgb(hue, 0.65, 0.9)
    return (float(r), float(g), float(b), float(alpha))
