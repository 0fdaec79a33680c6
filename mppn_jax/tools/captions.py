"""Caption bands of ``render``'s tiles (docs/policies.md, "Render"), drawn with Pillow.

One band per tile, above its picture: the policy (file, source set and index, consensus), the
episode (index in ``replay``'s sequence, seed, aggregation and horizon), the control step shown,
and one line per objective, name on the left and the episode's value on the right. The font is
the largest (8 to 18 px) in which every line fits the tile.
"""

from __future__ import annotations

from typing import List

import numpy as np

BACKGROUND, INK, DIM = (24, 24, 28), (240, 240, 240), (170, 170, 180)
PAD = 4


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)  # Pillow's bundled FreeType font
    except (TypeError, ImportError, OSError):  # Pillow without FreeType: its bitmap font
        return ImageFont.load_default()


def caption_lines(episode) -> List[tuple]:
    """``(left, right)`` text of each line of ``episode``'s band (a ``render.Episode``); right is
    ``""`` on line 1 (the step counter goes there) and ``None`` on line 2."""
    m = episode.policy.meta
    title = f"{episode.label} · {m['source']}[{m['index']}]" + (" · consensus" if m.get("consensus") else "")
    lines = [(title, ""), (f"episode {episode.episode} · seed {episode.seed} · {episode.aggregation} over "
                           f"T={m['horizon']}", None)]
    return lines + [(n, f"{v:.4g}") for n, v in episode.objectives.items()]


class Captions:
    """The bands of ``episodes``' tiles, ``width`` pixels wide; ``height`` is even (H.264's 4:2:0)."""

    def __init__(self, episodes, width: int, steps: int):
        from PIL import Image, ImageDraw

        self.episodes, self.width = episodes, width
        lines = [caption_lines(ep) for ep in episodes]
        self.font = self._fit(lines, f"t={steps}")
        self.line = int(self.font.getbbox("Ag")[3]) + 3
        self.height = 2 * ((max(map(len, lines)) * self.line + 2 * PAD + 1) // 2)
        self._static = []
        for caption in lines:
            img = Image.new("RGB", (width, self.height), BACKGROUND)
            draw = ImageDraw.Draw(img)
            for i, (left, right) in enumerate(caption):
                y = PAD + i * self.line
                draw.text((PAD, y), left, fill=DIM if right is None else INK, font=self.font)
                if right:
                    draw.text((width - PAD, y), right, fill=INK, font=self.font, anchor="ra")
            self._static.append(img)

    def _fit(self, lines, counter: str):
        from PIL import Image, ImageDraw

        draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
        for size in range(max(8, min(18, self.width // 18)), 7, -1):
            font = _font(size)
            width = lambda text: draw.textlength(text, font=font)  # noqa: E731
            widest = max(width(left) + width("  ") + width(counter if right == "" else right or "")
                         for caption in lines for left, right in caption)
            if widest <= self.width - 2 * PAD:
                break
        return font

    def band(self, k: int, t: int) -> np.ndarray:
        """Tile ``k``'s band at control step ``t``: ``(height, width, 3)`` uint8."""
        from PIL import ImageDraw

        img = self._static[k].copy()
        steps = self.episodes[k].steps
        text = f"t={t}" if t <= steps else f"ended, t={steps}"
        draw = ImageDraw.Draw(img)
        w = draw.textlength(text, font=self.font)
        # Over the end of a title too long for the counter beside it.
        draw.rectangle((self.width - w - 2 * PAD, 0, self.width, self.line + PAD), fill=BACKGROUND)
        draw.text((self.width - PAD, PAD), text, fill=INK, font=self.font, anchor="ra")
        return np.asarray(img)
