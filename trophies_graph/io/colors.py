"""One colour per person, the same in every export, video and viewer.

``person_color(h)`` is the RGB colour (3 ints in 0..255) of the h-th person of an estimate
(matplotlib's tab10 order, cycling); ``person_color_bgr`` the same for OpenCV drawing.
"""

from __future__ import annotations

#: tab10 (matplotlib's default cycle), RGB 0..255.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)
#: Names of the palette's colours, for legends.
PALETTE_NAMES: tuple[str, ...] = ("blue", "orange", "green", "red", "purple", "brown", "pink", "grey", "olive", "cyan")
#: Cameras (frusta) and scene points.
CAMERA_COLOR: tuple[int, int, int] = (60, 60, 60)
SCENE_POINT_COLOR: tuple[int, int, int] = (120, 120, 120)
FLOOR_COLOR: tuple[int, int, int] = (205, 205, 200)


def person_color(h: int) -> tuple[int, int, int]:
    """RGB colour of person index ``h`` (0-based)."""
    return PALETTE[int(h) % len(PALETTE)]


def color_name(h: int) -> str:
    """Name of person ``h``'s colour (legends)."""
    return PALETTE_NAMES[int(h) % len(PALETTE_NAMES)]


def person_color_bgr(h: int) -> tuple[int, int, int]:
    r, g, b = person_color(h)
    return (b, g, r)


__all__ = ["CAMERA_COLOR", "FLOOR_COLOR", "PALETTE", "PALETTE_NAMES", "color_name", "SCENE_POINT_COLOR", "person_color", "person_color_bgr"]
