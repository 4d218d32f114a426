"""The report renders the same content to Markdown (images beside it) and one self-contained HTML page."""

import base64

import cv2
import numpy as np

from dbtools.report import Report


def test_report_markdown_and_html(tmp_path):
    img = tmp_path / "src" / "plot.png"
    img.parent.mkdir()
    pixels = np.zeros((8, 12, 3), np.uint8)
    pixels[2:5, 3:9] = (0, 0, 255)
    cv2.imwrite(str(img), pixels)
    r = Report("demo <1>")
    r.heading("Results")
    r.table(["method", "accuracy"], [["sig", 0.91], ["src", 0.88]])
    r.image(img, "a plot")
    r.image(tmp_path / "nope.png", "missing")
    md, page = r.write(tmp_path / "out")
    text = md.read_text()
    assert "| sig | 0.91 |" in text and "![a plot](images/" in text
    copied = list((tmp_path / "out" / "images").iterdir())
    assert len(copied) == 1 and copied[0].read_bytes() == img.read_bytes()
    assert "missing image" in text
    h = page.read_text()
    assert "demo &lt;1&gt;" in h and "<td>0.88</td>" in h
    b64 = h.split("base64,")[1].split("'")[0]
    assert base64.b64decode(b64) == img.read_bytes()  # inlined, no external file needed
