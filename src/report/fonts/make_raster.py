"""Rasterises DejaVu Sans (printable ASCII) into the anti-aliased greymap BDF fonts of this folder.

Usage: python make_raster.py DejaVuSans.ttf src/report/fonts   (needs Pillow)

Each size is rendered with Pillow's FreeType rasteriser and written as DejaVuSans-<size>.bdf, a BDF
2.1 greymap font (SIZE's fourth field 8: one byte of coverage per pixel, as FontForge reads and
writes greymap BDF): per glyph the advance (DWIDTH), the bitmap's size and offset from the pen
position on the baseline (BBX), and its 8-bit coverage row by row (BITMAP, two hex digits a pixel).
The output depends only on the font file, Pillow's FreeType and the sizes; src/report/font.rs
reads these files.
"""
import os
import sys

SIZES = [11, 18]  # pixel sizes for text scale 1 and 2


def bdf(size, ascent, descent, glyphs):
    """The BDF text of one size; `glyphs` are (advance, dx, dy, w, h, coverage) of ASCII 32..126,
    dx from the pen position, dy from the top of the line (the ascent line)."""
    inked = [(dx, ascent - dy - h, w, h) for (_, dx, dy, w, h, _) in glyphs if w and h]
    left = min(x for x, _, _, _ in inked)
    bottom = min(y for _, y, _, _ in inked)
    right = max(x + w for x, _, w, _ in inked)
    top = max(y + h for _, y, _, h in inked)
    out = [
        "STARTFONT 2.1",
        f"COMMENT DejaVu Sans rasterised at {size} px by make_raster.py; licence: LICENSE-DejaVu.txt",
        f"FONT -DejaVu-DejaVu Sans-Book-R-Normal--{size}-{size * 10}-72-72-P-0-ISO10646-1",
        f"SIZE {size} 72 72 8",
        f"FONTBOUNDINGBOX {right - left} {top - bottom} {left} {bottom}",
        "STARTPROPERTIES 2",
        f"FONT_ASCENT {ascent}",
        f"FONT_DESCENT {descent}",
        "ENDPROPERTIES",
        f"CHARS {len(glyphs)}",
    ]
    for code, (adv, dx, dy, w, h, data) in zip(range(32, 127), glyphs):
        out += [
            f"STARTCHAR U+{code:04X}",
            f"ENCODING {code}",
            f"SWIDTH {round(adv * 1000 / size)} 0",
            f"DWIDTH {adv} 0",
            f"BBX {w} {h} {dx} {ascent - dy - h}",
            "BITMAP",
        ]
        out += ["".join(f"{v:02X}" for v in data[r * w:(r + 1) * w]) for r in range(h)]
        out.append("ENDCHAR")
    out.append("ENDFONT")
    return "\n".join(out) + "\n"


def main(path, folder):
    from PIL import Image, ImageDraw, ImageFont

    for size in SIZES:
        f = ImageFont.truetype(path, size)
        ascent, descent = f.getmetrics()
        glyphs = []
        for code in range(32, 127):
            ch = chr(code)
            adv = int(round(f.getlength(ch)))
            w = adv + size * 2
            h = ascent + descent + size
            img = Image.new("L", (w, h), 0)
            d = ImageDraw.Draw(img)
            pad = size
            d.text((pad, 0), ch, font=f, fill=255, anchor="la")
            bbox = img.getbbox()
            if bbox is None:
                glyphs.append((adv, 0, 0, 0, 0, []))
                continue
            x0, y0, x1, y1 = bbox
            crop = img.crop(bbox)
            data = list(crop.tobytes())
            glyphs.append((adv, x0 - pad, y0, x1 - x0, y1 - y0, data))
        with open(os.path.join(folder, f"DejaVuSans-{size}.bdf"), "w") as out:
            out.write(bdf(size, ascent, descent, glyphs))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
