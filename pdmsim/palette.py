"""The fixed agent colours shared by the MuJoCo world, the videos and the plan plots."""
from __future__ import annotations

import colorsys

_TAB10 = ((0.122, 0.467, 0.706), (1.000, 0.498, 0.055), (0.173, 0.627, 0.173),
          (0.839, 0.153, 0.157), (0.580, 0.404, 0.741), (0.549, 0.337, 0.294),
          (0.890, 0.467, 0.761), (0.498, 0.498, 0.498), (0.737, 0.741, 0.133),
          (0.090, 0.745, 0.812))


def agent_color(i: int, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """The fixed colour of agent ``i`` as (r, g, b, a) in [0, 1].

    The first ten are matplotlib's tab10; after that hues step by the golden ratio, so
    neighbouring indices stay distinguishable for any N.
    """
    if i < len(_TAB10):
        r, g, b = _TAB10[i]
    else:
        r, g, b = colorsys.hsv_to_rgb((i * 0.618033988749895) % 1.0, 0.65, 0.9)
    return (float(r), float(g), float(b), float(alpha))
