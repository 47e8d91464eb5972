"""Output writers (gpu.outputs): file layout per kind, exact EXR round trips with the colour space
tag, the stereo multi-view file, the quilt order, sequence numbering, all-or-nothing writes."""

from __future__ import annotations

import json

import numpy as np
import OpenImageIO as oiio
import pytest

import gpu.outputs as go
from flowschema.images import LINEAR_COLORSPACE, srgb_encode
from flowschema.plan import OutputSpec
from usd_plugin.errors import MinwarpError

H, W = 6, 10


def rgba(seed: int, alpha_one: bool = False) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.uniform(-0.5, 4.0, (H, W, 4)).astype(np.float32)
    img[..., 3] = 1.0 if alpha_one else rng.uniform(0.0, 1.0, (H, W))
    img[0, 0, :3] = np.float32(1e-30)  # a denormal-ish value must survive too
    return img


def read_subimages(path) -> list[tuple[oiio.ImageSpec, np.ndarray]]:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    out = []
    try:
        k = 0
        while inp.seek_subimage(k, 0):
            out.append((inp.spec(), inp.read_image(oiio.FLOAT)))
            k += 1
    finally:
        inp.close()
    return out


def read_png(path) -> np.ndarray:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    px = inp.read_image(oiio.UINT8)
    inp.close()
    return px


def expected_png(img: np.ndarray, premultiplied: bool = False) -> np.ndarray:
    rgb = img[..., :3].astype(np.float64) * (1.0 if premultiplied else img[..., 3:4].astype(np.float64))
    return np.round(srgb_encode(rgb) * 255.0).astype(np.uint8)


def files_in(d) -> list[str]:
    return sorted(p.name for p in d.iterdir())


def check_exr(path, img, name):
    (spec, px), = read_subimages(path)
    assert px.dtype == np.float32 and np.array_equal(px, img)
    assert spec.getattribute("oiio:ColorSpace") == LINEAR_COLORSPACE
    assert spec.alpha_channel == 3
    assert spec.getattribute("minwarp:output") == name
    return spec


def test_single(tmp_path):
    img = rgba(1)
    written = go.write_outputs(tmp_path / "out.exr", {"beauty": img}, (OutputSpec("beauty", "single", {}),),
                               metadata={"plan": "shot.usdc", "seed": 3, "minwarp:backend": "cpu"})
    assert written == [tmp_path / "out.exr", tmp_path / "out.png"]
    assert files_in(tmp_path) == ["out.exr", "out.png"]
    spec = check_exr(tmp_path / "out.exr", img, "beauty")
    assert spec.getattribute("minwarp:plan") == "shot.usdc"
    assert spec.getattribute("minwarp:seed") == "3"
    assert spec.getattribute("minwarp:backend") == "cpu"
    assert spec.getattribute("minwarp:alpha") == "straight"
    assert spec.getattribute("minwarp:kind") == "single"
    assert np.array_equal(read_png(tmp_path / "out.png"), expected_png(img))


def test_single_premultiplied_preview(tmp_path):
    img = rgba(2)
    go.write_outputs(tmp_path / "a.exr", {"beauty": img}, (OutputSpec("beauty", "single"),), premultiplied=True)
    assert read_subimages(tmp_path / "a.exr")[0][0].getattribute("minwarp:alpha") == "premultiplied"
    assert np.array_equal(read_png(tmp_path / "a.png"), expected_png(img, premultiplied=True))


def stereo_specs(frame=None):
    specs = []
    for eye, u in (("left", -1.0), ("right", 1.0)):
        params = {"eye": eye, "view_u": u, "view_u_spacing": 0.0}
        name = eye
        if frame is not None:
            params.update(frame=frame, frames=2, time=0.0, time_halfwidth=0.5)
            name = f"{eye}_frame_{frame:04d}"
        specs.append(OutputSpec(name, "stereo", params))
    return specs


def test_stereo_multiview(tmp_path):
    left, right = rgba(3), rgba(4)
    written = go.write_outputs(tmp_path / "st.exr", {"right": right, "left": left}, tuple(stereo_specs()))
    assert written == [tmp_path / "st.exr", tmp_path / "st.png"]
    assert files_in(tmp_path) == ["st.exr", "st.png"]
    subs = read_subimages(tmp_path / "st.exr")
    assert [s.getattribute("view") for s, _ in subs] == ["left", "right"]  # left = part 0 = default view
    for (spec, px), img in zip(subs, (left, right)):
        assert np.array_equal(px, img)
        assert spec.getattribute("oiio:ColorSpace") == LINEAR_COLORSPACE
        assert tuple(spec.channelnames) == ("R", "G", "B", "A")
        assert spec.getattribute("multiView") is None  # multi-part convention only
    # and through OpenEXR itself: two parts named after their views
    import OpenEXR

    f = OpenEXR.File(str(tmp_path / "st.exr"))
    assert [(p.name(), p.header["view"]) for p in f.parts] == [("left", "left"), ("right", "right")]
    sbs = read_png(tmp_path / "st.png")
    assert sbs.shape == (H, 2 * W, 3)
    assert np.array_equal(sbs[:, :W], expected_png(left)) and np.array_equal(sbs[:, W:], expected_png(right))


def lf_specs(n, m, frame=None):
    specs = []
    for i in range(n):
        for j in range(m):
            params = {"i": i, "j": j, "n": n, "m": m, "view_u": -1 + 2 * i / max(n - 1, 1), "view_u_spacing": 1.0}
            name = f"view_{i}_{j}"
            if frame is not None:
                params.update(frame=frame, frames=2)
                name += f"_frame_{frame:04d}"
            specs.append(OutputSpec(name, "lightfield", params))
    return specs


def test_lightfield_views_and_quilt(tmp_path):
    n, m = 3, 2
    specs = lf_specs(n, m)
    imgs = {s.name: rgba(10 + k) for k, s in enumerate(specs)}
    written = go.write_outputs(tmp_path / "lf.exr", imgs, tuple(specs))
    views = [f"lf.view_{i}_{j}.exr" for j in range(m) for i in range(n)]  # quilt order k = j n + i
    quilt_name = f"lf.quilt_qs{n}x{m}a{W / H:.4g}.png"  # Looking Glass naming
    assert [p.name for p in written] == views + [quilt_name]
    assert files_in(tmp_path) == sorted(views + [quilt_name])
    for s in specs:
        spec = check_exr(tmp_path / f"lf.{s.name}.exr", imgs[s.name], s.name)
        assert json.loads(spec.getattribute("minwarp:params"))["i"] == s.params["i"]
        assert spec.getattribute("view") == s.name
        assert list(spec.getattribute("multiView")) == [v[3:-4] for v in views]
    quilt = read_png(tmp_path / quilt_name)
    assert quilt.shape == (m * H, n * W, 3)
    for s in specs:
        i, j = s.params["i"], s.params["j"]
        assert np.array_equal(go.quilt_tile(quilt, i, j, n, m), expected_png(imgs[s.name]))
    # bottom-left tile is view_0_0 (Looking Glass order), top-right the last view
    assert np.array_equal(quilt[(m - 1) * H:, :W], expected_png(imgs["view_0_0"]))
    assert np.array_equal(quilt[:H, (n - 1) * W:], expected_png(imgs[f"view_{n - 1}_{m - 1}"]))
    inp = oiio.ImageInput.open(str(tmp_path / quilt_name))
    assert inp.spec().getattribute("minwarp:quilt") == f"{n}x{m}"
    inp.close()


def upsample_specs(k):
    return tuple(OutputSpec(f"frame_{j:04d}", "upsample", {"frame": j, "frames": k, "time": -1 + 2 * (j + 1) / (k + 1)})
                 for j in range(k))


def test_upsample_sequence(tmp_path):
    specs = upsample_specs(3)
    imgs = {s.name: rgba(20 + j) for j, s in enumerate(specs)}
    written = go.write_outputs(tmp_path / "seq.exr", imgs, specs)
    assert [p.name for p in written] == ["seq.0001.exr", "seq.0001.png", "seq.0002.exr", "seq.0002.png",
                                         "seq.0003.exr", "seq.0003.png"]
    for j, s in enumerate(specs):
        check_exr(tmp_path / f"seq.{j + 1:04d}.exr", imgs[s.name], s.name)


def test_upsample_hash_substitution_and_first_frame(tmp_path):
    specs = upsample_specs(2)
    imgs = {s.name: rgba(30 + j) for j, s in enumerate(specs)}
    written = go.write_outputs(tmp_path / "shot_####_v2.exr", imgs, specs, first_frame=1001)
    assert [p.name for p in written] == ["shot_1001_v2.exr", "shot_1001_v2.png", "shot_1002_v2.exr", "shot_1002_v2.png"]
    # frame from the name alone when params lack it
    bare = tuple(OutputSpec(s.name, "upsample", {}) for s in specs)
    written = go.write_outputs(tmp_path / "b.##.exr", imgs, bare)
    assert [p.name for p in written if p.suffix == ".exr"] == ["b.01.exr", "b.02.exr"]


def test_stereo_and_lightfield_sequences(tmp_path):
    specs = tuple(stereo_specs(0) + stereo_specs(1))
    imgs = {s.name: rgba(40 + k) for k, s in enumerate(specs)}
    written = go.write_outputs(tmp_path / "st.exr", imgs, specs)
    assert [p.name for p in written] == ["st.0001.exr", "st.0001.png", "st.0002.exr", "st.0002.png"]
    subs = read_subimages(tmp_path / "st.0002.exr")
    assert [s.getattribute("view") for s, _ in subs] == ["left", "right"]
    assert np.array_equal(subs[1][1], imgs["right_frame_0001"])

    lf = tuple(lf_specs(2, 1, 0) + lf_specs(2, 1, 1))
    imgs = {s.name: rgba(50 + k) for k, s in enumerate(lf)}
    written = go.write_outputs(tmp_path / "lf.####.exr", imgs, lf)
    q = f"_qs2x1a{W / H:.4g}.png"
    assert [p.name for p in written] == ["lf.view_0_0.0001.exr", "lf.view_1_0.0001.exr", "lf.quilt.0001" + q,
                                         "lf.view_0_0.0002.exr", "lf.view_1_0.0002.exr", "lf.quilt.0002" + q]
    check_exr(tmp_path / "lf.view_1_0.0002.exr", imgs["view_1_0_frame_0001"], "view_1_0_frame_0001")


def test_single_plus_stereo_names(tmp_path):
    specs = (OutputSpec("beauty", "single"),) + tuple(stereo_specs())
    imgs = {s.name: rgba(60 + k) for k, s in enumerate(specs)}
    written = go.write_outputs(tmp_path / "o.exr", imgs, specs)
    assert [p.name for p in written] == ["o.exr", "o.png", "o.stereo.exr", "o.stereo.png"]


@pytest.mark.parametrize("case", ["missing", "shape", "mismatch", "suffix", "folder", "hash_no_seq",
                                  "no_right", "lf_hole", "kind", "parent_file"])
def test_bad_input_writes_nothing(tmp_path, case):
    specs = (OutputSpec("beauty", "single"),)
    imgs = {"beauty": rgba(1)}
    path = tmp_path / "o.exr"
    if case == "missing":
        imgs = {"other": rgba(1)}
    elif case == "shape":
        imgs = {"beauty": rgba(1)[..., :3]}
    elif case == "mismatch":
        specs = tuple(stereo_specs())
        imgs = {"left": rgba(1), "right": rgba(2)[:-1]}
    elif case == "suffix":
        path = tmp_path / "o.png"
    elif case == "folder":
        path.mkdir()
    elif case == "hash_no_seq":
        path = tmp_path / "o.####.exr"
    elif case == "no_right":
        specs = tuple(stereo_specs())[:1]
        imgs = {"left": rgba(1)}
    elif case == "lf_hole":
        specs = tuple(lf_specs(2, 2))[:-1]
        imgs = {s.name: rgba(1) for s in specs}
    elif case == "kind":
        specs = (OutputSpec("beauty", "mono"),)
    elif case == "parent_file":
        (tmp_path / "f").write_text("x")
        path = tmp_path / "f" / "o.exr"
    before = files_in(tmp_path)
    with pytest.raises(MinwarpError):
        go.write_outputs(path, imgs, specs)
    assert files_in(tmp_path) == before


def test_failure_mid_way_leaves_no_files(tmp_path, monkeypatch):
    specs = tuple(lf_specs(2, 2))
    imgs = {s.name: rgba(70 + k) for k, s in enumerate(specs)}
    calls = []
    real = go.encode_exr

    def flaky(path, rgba_, metadata=None):
        calls.append(path)
        if len(calls) == 3:
            raise OSError(28, "No space left on device", str(path))
        return real(path, rgba_, metadata)

    monkeypatch.setattr(go, "encode_exr", flaky)
    with pytest.raises(MinwarpError, match="No space left"):
        go.write_outputs(tmp_path / "lf.exr", imgs, specs)
    assert len(calls) == 3
    assert files_in(tmp_path) == []


def test_failure_while_renaming_removes_placed_files(tmp_path):
    specs = tuple(lf_specs(2, 1))
    imgs = {s.name: rgba(80 + k) for k, s in enumerate(specs)}
    quilt = f"lf.quilt_qs2x1a{W / H:.4g}.png"
    (tmp_path / quilt).mkdir()  # the last rename cannot replace a folder
    with pytest.raises(MinwarpError):
        go.write_outputs(tmp_path / "lf.exr", imgs, specs)
    assert files_in(tmp_path) == [quilt]
    assert not any((tmp_path / quilt).iterdir())


def test_existing_outputs_untouched_on_failure(tmp_path, monkeypatch):
    img = rgba(90)
    go.write_outputs(tmp_path / "o.exr", {"beauty": img}, (OutputSpec("beauty", "single"),))
    old = (tmp_path / "o.exr").read_bytes()

    def boom(path, rgba_, attributes=None):
        raise RuntimeError("preview failed")

    monkeypatch.setattr(go, "encode_png", boom)
    with pytest.raises(RuntimeError):
        go.write_outputs(tmp_path / "o.exr", {"beauty": rgba(91)}, (OutputSpec("beauty", "single"),))
    assert files_in(tmp_path) == ["o.exr", "o.png"]
    assert (tmp_path / "o.exr").read_bytes() == old
