"""Colour keys: what every status colour, marker and span in the tracking views and timelines means
(shown under the timelines, and in full in the Tracking panel's F1 help)."""

from __future__ import annotations

from PySide6.QtWidgets import QHBoxLayout, QLabel, QWidget

from app.gui.widgets.stream_view import SOURCE_COLOURS
from capture.store import STATUS_NAMES

TIMELINE_MARKS: tuple[tuple[str, str], ...] = (
    ("▲", "edited frame (annotated or corrected)"), ("┃", "current frame (orange)"),
    ("▬", "utterance (light span)"), ("▬", "excluded span (brown span)"),
    ("┆", "start / end of a span (white dashed lines)"),
    ("—", "fit error, left axis (light grey)"), ("—", "audio, right axis (tan)"))
# the timeline's own colours (app/gui/widgets/timeline.py), none of them a status colour: one meaning each
MARK_COLOURS = ("rgb(250,130,220)", "rgb(255,150,0)", "rgb(200,200,200)", "rgb(150,95,40)",
                "rgb(235,235,235)", "rgb(230,230,230)", "rgb(215,185,140)")


def swatch(colour: str, text: str, mark: str = "■") -> str:
    """Rich text: a coloured mark (any CSS colour) and what it means; every colour key is built of these."""
    return f"<span style='color: {colour}; font-size: 14px'>{mark}</span>&nbsp;{text}"


VIEW_MARKS: tuple[tuple[str, str, str], ...] = (
    ("●", "rgb(255,255,255)", "selected point (drag it; Shift+drag lassoes a group, white dashed outline)"),
    ("—", "rgba(255,255,255,0.5)", "face mesh between the landmarks"),
    ("—", "rgb(255,200,0)", "epipolar curve of each selected point of the focused view, in the other views: "
                           "its match must lie on it"),
    ("+", "rgb(0,230,255)", "selected points triangulated from every view and projected back into this one"))


def view_key_html() -> str:
    """Rich text: the marks drawn over a camera view besides the status-coloured points."""
    return "<br>".join(swatch(c, t, m) for m, c, t in VIEW_MARKS)


def status_key_html(codes: tuple[int, ...] | None = None) -> str:
    """Rich text: a coloured swatch and the name of each status (frames in the band, points in the views)."""
    codes = tuple(SOURCE_COLOURS) if codes is None else codes
    items = []
    for code in codes:
        r, g, b = SOURCE_COLOURS[code]
        items.append(swatch(f"rgb({r},{g},{b})", STATUS_NAMES[code].replace("_", " ")))
    return "&nbsp;&nbsp; ".join(items)


def tracking_help_html() -> str:
    """The Tracking panel's F1 text about what it draws: point colours, view marks, every timeline mark."""
    timeline = "<br>".join(swatch(c, t, m) for (m, t), c in zip(TIMELINE_MARKS, MARK_COLOURS, strict=True))
    return ("<h4>Landmark points</h4><p>Each point is coloured by where its position came from (the same "
            f"colours as the timeline's status band):<br>{status_key_html().replace('&nbsp;&nbsp; ', '<br>')}</p>"
            f"<h4>Marks over the views</h4><p>{view_key_html()}</p>"
            "<h4>Timelines (one per camera, x: take frame)</h4><p>The coloured band under the curve is each "
            "frame's status (colours above); above it:<br>" + timeline +
            "<br>The fit error is in the fitter's units, clipped at 1.2 times its 99th percentile; the audio is "
            "scaled to peak 1. Click a timeline to jump to that frame.</p>")


def timeline_key_html() -> str:
    """Rich text: the timeline's markers and spans."""
    return "&nbsp;&nbsp; ".join(swatch(c, t, m) for (m, t), c in zip(TIMELINE_MARKS, MARK_COLOURS, strict=True))


class ColourKey(QWidget):
    """Two lines under the timelines: the status colours (band and points) and the timeline's markers."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QHBoxLayout(self)
        lay.setContentsMargins(2, 0, 2, 0)
        self.label = QLabel(f"status (band, points): {status_key_html()}<br>timeline: {timeline_key_html()}")
        self.label.setWordWrap(True)
        self.label.setToolTip("Status colours are the same in the timeline band and on the landmark points "
                              "of the views: a point shows where its position came from.")
        lay.addWidget(self.label)


# a flagged (suspicious) frame or span, wherever a panel lists or shades one: no status or timeline colour
FLAGGED_RGB = (190, 30, 160)
FLAGGED_TEXT = "flagged: a suspicious frame or span, to look at (its reason is listed)"


def flagged_key_html() -> str:
    """Rich text: the flagged colour and what it means."""
    r, g, b = FLAGGED_RGB
    return swatch(f"rgb({r},{g},{b})", FLAGGED_TEXT)
