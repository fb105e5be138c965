"""The compensatory display of the seed paper's Fig. 4b, drawn on a pygame Surface.

A fixed horizon line across the centre of the screen, a pitch scale in degrees, and the
aircraft symbol offset from the horizon by the tracking error: ``e > 0`` (the aircraft is below
its target pitch) draws the symbol ``e`` degrees *below* the line, so pulling the stick back
(``u > 0``) brings it up to the line. Nothing else is shown during a run: the task is
compensatory, the participant sees only e.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SKY = (24, 54, 96)
GROUND = (92, 64, 38)
LINE = (235, 235, 235)
SYMBOL = (255, 196, 0)
TEXT = (245, 245, 245)


@dataclass(frozen=True)
class Geometry:
    width: int = 800
    height: int = 600
    px_per_deg: float = 40.0  # scale: at 800 x 600, +-7 deg fit on the screen
    max_deg: float = 7.0  # the symbol stops at the edge of the scale (it never leaves the screen)

    @property
    def horizon_y(self) -> int:
        return self.height // 2

    def symbol_y(self, e_deg: float) -> float:
        """Screen row of the symbol's centre for an error e [deg] (rows grow downwards)."""
        if not math.isfinite(e_deg):
            e_deg = 0.0
        e = max(-self.max_deg, min(self.max_deg, e_deg))
        return self.horizon_y + e * self.px_per_deg


def draw(surface, e_deg: float | None, geom: Geometry, lines: list[str] | None = None, font=None) -> None:
    """One frame: horizon, scale, symbol at e (none when ``e_deg`` is None: between runs), and
    optional centred text lines (messages between runs)."""
    import pygame

    w, h, hy = geom.width, geom.height, geom.horizon_y
    surface.fill(SKY, pygame.Rect(0, 0, w, hy))
    surface.fill(GROUND, pygame.Rect(0, hy, w, h - hy))
    pygame.draw.line(surface, LINE, (0, hy), (w - 1, hy), 3)
    # pitch scale: a tick every degree, labelled every 2 degrees
    cx = w // 2
    for d in range(-int(geom.max_deg), int(geom.max_deg) + 1):
        if d == 0:
            continue
        y = int(round(hy + d * geom.px_per_deg))
        half = 30 if d % 2 == 0 else 15
        pygame.draw.line(surface, LINE, (cx - 150 - half, y), (cx - 150 + half, y), 1)
        pygame.draw.line(surface, LINE, (cx + 150 - half, y), (cx + 150 + half, y), 1)
        if font is not None and d % 2 == 0:
            lab = font.render(f"{abs(d)}", True, LINE)
            surface.blit(lab, (cx - 150 - half - lab.get_width() - 6, y - lab.get_height() // 2))
            surface.blit(lab, (cx + 150 + half + 6, y - lab.get_height() // 2))
    if e_deg is not None:
        y = int(round(geom.symbol_y(e_deg)))
        # the aircraft symbol: two wings with down-turned ends and a centre dot
        wing, gap, drop = 90, 22, 14
        for s in (-1, 1):
            pygame.draw.line(surface, SYMBOL, (cx + s * gap, y), (cx + s * (gap + wing), y), 7)
            pygame.draw.line(surface, SYMBOL, (cx + s * gap, y - 3), (cx + s * gap, y + drop), 7)
        pygame.draw.circle(surface, SYMBOL, (cx, y), 6)
    if lines and font is not None:
        total = sum(font.get_linesize() for _ in lines)
        y0 = h // 4 - total // 2
        for k, text in enumerate(lines):
            img = font.render(text, True, TEXT)
            surface.blit(img, (cx - img.get_width() // 2, y0 + k * font.get_linesize()))


def snapshot(path, e_deg: float | None, geom: Geometry = Geometry(), lines=None) -> None:
    """Render one frame offscreen to a PNG (no window, no video driver needed)."""
    import os

    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    pygame.font.init()
    surf = pygame.Surface((geom.width, geom.height))
    draw(surf, e_deg, geom, lines, pygame.font.Font(None, 30))
    pygame.image.save(surf, str(path))
