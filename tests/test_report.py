"""The HTML report: escaping, relative links that exist, thumbnails and tiles, and a real browser's view of it."""

from __future__ import annotations

import json
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote

import cv2
import numpy as np
import pytest
import torch

from fadiv_cli.errors import OutputError
from fadiv_cli.report import ReportScene, files_dir, safe_name, scene_assets, write_report, write_thumbnail
from fadiv_cli.writers import MaskWriter, VideoWriter

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


class Links(HTMLParser):
    """Every src / href of a page, and the text outside tags."""

    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.tags: list[str] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.links += [v for k, v in attrs if k in ("src", "href") and v is not None]

    def handle_data(self, data):
        self.text.append(data)


def parse(path: Path) -> Links:
    p = Links()
    p.feed(path.read_text(encoding="utf-8"))
    return p


def broken_links(report: Path) -> list[str]:
    """Links that leave the page's folder tree by URL scheme, or point at no file (anchors must exist)."""
    page = report.read_text(encoding="utf-8")
    bad = []
    for link in parse(report).links:
        if link.startswith("#"):
            if f'id="{link[1:]}"' not in page:
                bad.append(link)
        elif ":" in link.split("/")[0] or link.startswith("//") or not (report.parent / unquote(link)).is_file():
            bad.append(link)
    return bad


def write_video(path: Path, frames=12, fps=12.0, size=(64, 48)):
    w = VideoWriter(path, fps=fps).open()
    for i in range(frames):
        img = torch.zeros(3, size[1], size[0])
        img[:, :, : (i + 1) * size[0] // frames] = 0.8
        w.write(i, img)
    w.close()
    return path


def sample_report(tmp_path: Path) -> Path:
    out = tmp_path / "out dir"
    scene_dir = out / "a & b #1"
    scene_dir.mkdir(parents=True)
    video = write_video(scene_dir / "video.mp4")
    report = out / "report.html"
    thumb = write_thumbnail(torch.rand(3, 40, 60), files_dir(report) / "x" / "input_0.jpg")
    preview = write_thumbnail(torch.rand(3, 80, 120), scene_dir / "preview.png")
    good = ReportScene(name="a & b #1", video=video, inputs=[("<v0>", thumb)], preview=preview,
                       figures={"frames": "12", "seconds": "0.5"}, warnings=["lens distortion <k1> ignored"])
    frames = ReportScene(name="frames only", frames=[thumb], figures={"frames": "1"})
    bad = ReportScene(name="broken <scene>", status="failed",
                      error="could not read <script>alert('x')</script> & more: pass --near and --far")
    return write_report(report, "fadiv batch", [good, frames, bad], {"root": "/data/<root>", "model": "classic"})


def test_report_escapes_user_strings_and_links_relatively(tmp_path):
    report = sample_report(tmp_path)
    page = report.read_text(encoding="utf-8")
    p = parse(report)
    assert "script" not in p.tags  # the message's <script> stays text
    text = "".join(p.text)
    assert "could not read <script>alert('x')</script> & more: pass --near and --far" in text
    assert "broken <scene>" in text and "<v0>" in text and "/data/<root>" in text
    assert "Warning: lens distortion <k1> ignored" in text
    assert broken_links(report) == []
    assert "a%20%26%20b%20%231/video.mp4" in page  # quoted: '&' and '#' cannot break the link
    assert not any(link.startswith(("/", "http", "file:")) for link in p.links)
    assert "video" in p.tags and "source" in p.tags
    assert 'href="#scene-2"' in page  # the failures list links to the failed scene's section
    assert not list(report.parent.glob(".*.tmp"))


def test_broken_link_check_catches_a_missing_file(tmp_path):
    report = sample_report(tmp_path)
    (tmp_path / "out dir" / "a & b #1" / "preview.png").unlink()
    assert broken_links(report) == ["a%20%26%20b%20%231/preview.png", "a%20%26%20b%20%231/preview.png"]


def test_report_moves_with_its_folder(tmp_path):
    report = sample_report(tmp_path)
    moved = shutil.move(str(tmp_path / "out dir"), str(tmp_path / "elsewhere"))
    assert broken_links(Path(moved) / report.name) == []


def test_write_report_needs_its_folder(tmp_path):
    with pytest.raises(OutputError, match="report folder .* does not exist: create it first"):
        write_report(tmp_path / "nope" / "r.html", "t", [])


def test_scene_assets_thumbnails_mask_and_depth_tiles(tmp_path, tiny_scene):
    from fadiv_cli.scenes import load_scene

    views = load_scene(tiny_scene).views[:2]
    masks = tmp_path / "masks"
    mw = MaskWriter(masks).open()
    for i in range(5):
        m = torch.rand(4, 8, 10)
        mw.write(i, m / m.sum(0, keepdim=True))
    depth = tmp_path / "depth"
    depth.mkdir()
    for i in range(5):  # a 16-bit data PNG and an 8-bit colour preview per frame
        cv2.imwrite(str(depth / f"{i:06d}.png"), np.full((8, 10), 1000 * i, np.uint16))
        cv2.imwrite(str(depth / f"{i:06d}_color.png"), np.full((8, 10, 3), 40 * i, np.uint8))
    report = tmp_path / "report.html"
    a = scene_assets(report, "sc/one", views, masks_dir=masks, depth_dir=depth, frame_count=5, tiles=3)
    folder = tmp_path / "report_files" / "sc_one"
    assert [n for n, _ in a["inputs"]] == ["v0", "v1"]
    assert [p for _, p in a["inputs"]] == [folder / "input_0_v0.jpg", folder / "input_1_v1.jpg"]
    assert cv2.imread(str(folder / "input_0_v0.jpg")).shape == (32, 48, 3)  # small images are not enlarged
    assert [c for c, _ in a["mask_tiles"]] == [f"frame {i}: planes near to far" for i in (0, 2, 4)]
    tile = cv2.imread(str(a["mask_tiles"][0][1]))
    assert tile.shape == (16, 20, 3)  # 4 planes in a 2x2 mosaic
    assert [p.name for _, p in a["depth_tiles"]] == ["000000_color.png", "000002_color.png", "000004_color.png"]


def test_safe_name():
    assert safe_name("a/b c") == "a_b_c"
    assert safe_name("..") == "scene"


PROBE = """<script>
function probe() {
  const r = {videos: [], images: [], h264: document.createElement('video').canPlayType('video/mp4; codecs="avc1.42E01E"')};
  for (const v of document.querySelectorAll('video'))
    r.videos.push({ready: v.readyState, duration: v.duration, width: v.videoWidth, height: v.videoHeight,
                   error: v.error ? v.error.code : null});
  for (const i of document.querySelectorAll('img')) r.images.push({src: i.getAttribute('src'), ok: i.complete && i.naturalWidth > 0});
  const p = document.createElement('pre'); p.id = 'fadiv-probe'; p.textContent = JSON.stringify(r);
  document.body.appendChild(p);
}
let tries = 0;
function wait() {
  const vs = [...document.querySelectorAll('video')];
  if (tries++ < 100 && vs.some(v => v.readyState < 1 && !v.error)) setTimeout(wait, 50); else probe();
}
window.addEventListener('load', wait);
</script>"""


def browser_view(report: Path) -> dict:
    """What Chromium sees of the report: a copy of the page with a probe script, its DOM dumped."""
    probe = report.with_name("probe_" + report.name)
    probe.write_text(report.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), encoding="utf-8")
    try:
        res = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--dump-dom",
                              "--virtual-time-budget=10000", probe.resolve().as_uri()],
                             capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    start = res.stdout.find('<pre id="fadiv-probe">')
    assert start >= 0, res.stdout[-2000:] + res.stderr[-2000:]
    body = res.stdout[start + len('<pre id="fadiv-probe">'):]
    import html

    return json.loads(html.unescape(body[: body.find("</pre>")]))


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed")
def test_report_in_chromium_video_loads_and_images_show(tmp_path):
    report = sample_report(tmp_path)
    seen = browser_view(report)
    assert len(seen["videos"]) == 1
    v = seen["videos"][0]
    assert v["error"] is None and v["ready"] >= 1  # HAVE_METADATA at least
    assert v["duration"] == pytest.approx(1.0, abs=0.1)  # 12 frames at 12 fps
    assert (v["width"], v["height"]) == (64, 48)
    assert seen["images"] and all(i["ok"] for i in seen["images"]), seen["images"]


def test_figures_from_summary():
    from fadiv_cli.report import figures_from_summary

    s = {"scene": "x", "views": ["a", "b"], "model": "classic", "weights": None, "trajectory": "demo", "frames": 10,
         "rendered": 4, "skipped": 6, "width": 64, "height": 48, "planes": 64, "seconds": 1.5,
         "frames_per_second": 2.667, "depth": "depth range [2, 20] (scene file)"}
    assert figures_from_summary(s) == {
        "views": "a, b", "model": "classic", "trajectory": "demo", "frames": "10 (4 rendered, 6 kept from before)",
        "size": "64x48", "planes": "64", "seconds": "1.5", "frames per second": "2.667",
        "depth": "depth range [2, 20] (scene file)"}


def test_long_messages_are_cut_in_the_table_but_whole_in_the_section(tmp_path):
    msg = "x" * 300
    report = write_report(tmp_path / "r.html", "t", [ReportScene(name="a"), ReportScene(name="b", status="failed", error=msg)])
    page = report.read_text(encoding="utf-8")
    assert "x" * 159 + "\u2026" in page and f'<pre class="error">{msg}</pre>' in page


def test_notes_are_not_warnings(tmp_path):
    report = write_report(tmp_path / "r.html", "t", [ReportScene(name="a", notes=["views 1, 2 chosen"],
                                                                 warnings=["distortion <k1>"])])
    text = "".join(parse(report).text)
    assert "Note: views 1, 2 chosen" in text and "Warning: distortion <k1>" in text
    assert "Warning: views" not in text
