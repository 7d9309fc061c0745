"""`tracker mark`: the configured mark at exact scale, as SVG (and, with ``--pdf``, a PDF).

The SVG's width and height are in mm and its viewBox too, so one unit is one millimetre.
The PDF is one A4 page (written here: plain vector operators, the base-14 Helvetica, so
no dependency and no surprise in scale) with the sheet centred and ``/PrintScaling
/None``, so viewers default to actual size. What is drawn is :mod:`tracker.mark_sheet`'s.
Both files are written beside their names and renamed into place together: a failed run
leaves neither.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from tracker.app.files import write_all
from tracker.errors import InputError
from tracker.mark_sheet import Path as SheetPath
from tracker.mark_sheet import Sheet, sheet

#: A4 in mm, and points per mm.
A4_MM = (210.0, 297.0)
PT = 72 / 25.4


def _n(x: float) -> str:
    return f"{x + 0.0:.4f}".rstrip("0").rstrip(".")


def _rgb(c) -> str:
    return f"rgb({c[0]},{c[1]},{c[2]})"


def svg(s: Sheet) -> str:
    """The sheet as an SVG document (1 user unit = 1 mm)."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{_n(s.width)}mm" '
        f'height="{_n(s.height)}mm" viewBox="0 0 {_n(s.width)} {_n(s.height)}">',
        "<title>marker-tracker mark (print at 100 %)</title>",
    ]
    for it in s.items:
        if isinstance(it, SheetPath):
            pts = " ".join(f"{_n(u)},{_n(v)}" for u, v in it.points)
            style = f'fill="{_rgb(it.fill) if it.fill else "none"}"'
            if it.stroke is not None:
                style += f' stroke="{_rgb(it.stroke)}" stroke-width="{_n(it.width)}"'
                if it.dash:
                    style += f' stroke-dasharray="{" ".join(map(_n, it.dash))}"'
            tag = "polygon" if it.closed else "polyline"
            out.append(f'<{tag} id="{it.id}" points="{pts}" {style}/>')
        else:
            out.append(
                f'<text id="{it.id}" x="{_n(it.at[0])}" y="{_n(it.at[1])}" '
                f'font-family="Helvetica, Arial, sans-serif" font-size="{_n(it.size)}" '
                f'fill="{_rgb(it.color)}">{escape(it.text)}</text>'
            )
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _pdf_text(text: str) -> str:
    raw = text.encode("cp1252", errors="replace").decode("latin-1")
    return raw.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


def _pdf_ops(s: Sheet, ox: float, oy: float) -> list[str]:
    """The page's content: each item after a ``% id`` comment, in points from the page's
    bottom-left corner; the sheet's top-left at (``ox``, ``oy``) mm from the page's."""
    page_h = A4_MM[1]

    def xy(u: float, v: float) -> str:
        return f"{(ox + u) * PT:.3f} {(page_h - oy - v) * PT:.3f}"

    ops = []
    for it in s.items:
        ops.append(f"% {it.id}")
        if isinstance(it, SheetPath):
            ops.append("q")
            if it.fill is not None:
                ops.append("{:.4f} {:.4f} {:.4f} rg".format(*(c / 255 for c in it.fill)))
            if it.stroke is not None:
                ops.append("{:.4f} {:.4f} {:.4f} RG".format(*(c / 255 for c in it.stroke)))
                ops.append(f"{it.width * PT:.3f} w")
                dash = " ".join(f"{d * PT:.3f}" for d in it.dash)
                ops.append(f"[{dash}] 0 d")
            (u0, v0), *rest = it.points
            ops.append(f"{xy(u0, v0)} m " + " ".join(f"{xy(u, v)} l" for u, v in rest))
            paint = {(True, True): "b", (True, False): "f", (False, True): "S"}
            closed = it.closed and it.stroke is not None
            op = paint[(it.fill is not None, it.stroke is not None)]
            ops.append(("h " if closed and op == "S" else "") + op)
            ops.append("Q")
        else:
            color = "{:.4f} {:.4f} {:.4f} rg".format(*(c / 255 for c in it.color))
            ops.append(
                f"BT /F1 {it.size * PT:.3f} Tf {color} {xy(*it.at)} Td ({_pdf_text(it.text)}) Tj ET"
            )
    return ops


def pdf(s: Sheet) -> bytes:
    """The sheet centred on one A4 page, as a PDF file. ValueError if it does not fit."""
    w, h = A4_MM
    if s.width > w or s.height > h:
        raise ValueError(f"the sheet is {s.width:g} × {s.height:g} mm, larger than A4 (210 × 297)")
    content = "\n".join(_pdf_ops(s, (w - s.width) / 2, (h - s.height) / 2)).encode("latin-1")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R /ViewerPreferences << /PrintScaling /None >> >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w * PT:.3f} {h * PT:.3f}] "
        "/Contents 4 0 R /Resources << /Font << /F1 5 0 R >> >> >>".encode(),
        b"<< /Length %d >>\nstream\n%s\nendstream" % (len(content), content),
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n%s\nendobj\n" % (i, body)
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % o for o in offsets)
    out += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (
        len(objects) + 1,
        xref,
    )
    return bytes(out)


def _marker(config: str | None):
    from tracker.app.config import MarkerConfig, load

    if config is None:
        return "", MarkerConfig()  # config/default.toml's mark
    cfg = load(config)
    return f"{cfg.path}: ", cfg.marker


def write_mark(out: str, config: str | None = None, with_pdf: bool = False) -> str:
    """Write the mark of ``config`` (default: the default mark) to ``out`` (.svg) and, with
    ``with_pdf``, beside it as .pdf; returns what was written, for the user."""
    from tracker.app.config import GreyPolarity, MarkerMode

    where, m = _marker(config)
    out_path = Path(out)
    if out_path.suffix.lower() != ".svg":
        raise InputError(f"{out}: --out: expected a file name ending in .svg")
    if not out_path.parent.is_dir():
        raise InputError(f"{out}: --out: no folder {out_path.parent}")
    bright = m.mode == MarkerMode.GREY and m.grey_polarity == GreyPolarity.BRIGHT
    try:
        s = sheet(m.points, m.color_bgr, m.front, bright_plate=bright)
    except ValueError as e:
        raise InputError(f"{where}marker.points: {e}") from None
    files = {out_path: svg(s).encode()}
    if with_pdf:
        try:
            files[out_path.with_suffix(".pdf")] = pdf(s)
        except ValueError as e:
            raise InputError(f"{out}: --pdf: {e}") from None
    write_all(files)
    names = " and ".join(str(p) for p in files)
    return f"wrote {names}: the sheet is {s.width:g} × {s.height:g} mm; print at 100 %"
