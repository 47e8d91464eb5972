"""gpu.shaders: #include resolution and #define injection, without GL."""

from __future__ import annotations

import pytest

from gpu import shaders
from usd_plugin.errors import MinwarpError


def write(tmp_path, files):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return tmp_path


def test_includes_are_resolved_recursively_and_once(tmp_path):
    root = write(tmp_path, {
        "main.glsl": '#version 430\n#include "a.glsl"\n#include "lib/b.glsl"\nvoid main() {}\n',
        "a.glsl": '#include "lib/b.glsl"\nfloat a() { return b(); }\n',
        "lib/b.glsl": "float b() { return 1.0; }\n",
    })
    text = shaders.source("main.glsl", root=root)
    assert text.count("float b()") == 1  # included by a.glsl and main.glsl: once
    assert text.index("float b()") < text.index("float a()") < text.index("void main()")
    assert "#include" not in text
    assert text.splitlines()[0] == "#version 430"


def test_defines_go_right_after_version_with_glsl_spelling(tmp_path):
    root = write(tmp_path, {"m.glsl": "// header\n#version 430\nvoid main() {}\n"})
    text = shaders.source("m.glsl", {"LOCAL": 64, "LIT": True, "KAPPA_D": 0.02, "SCALE": 2.0, "NAME": "x"}, root=root)
    lines = text.splitlines()
    assert lines[1] == "#version 430"
    assert lines[2:7] == ["#define LOCAL 64", "#define LIT 1", "#define KAPPA_D 0.02LF", "#define SCALE 2.0",
                          "#define NAME x"]
    assert lines[7] == "#line 3"  # the compiler's line numbers stay those of the file
    assert shaders.format_define("Z_D", 1.0 / 3.0) == f"#define Z_D {1.0 / 3.0!r}LF"  # round-trips
    with pytest.raises(MinwarpError, match="identifier"):
        shaders.format_define("2bad", 1)


def test_missing_include_names_the_file_and_line(tmp_path):
    root = write(tmp_path, {"m.glsl": '#version 430\n\n#include "nope.glsl"\n'})
    with pytest.raises(MinwarpError, match=r"'nope.glsl' not found \(included from m.glsl:3"):
        shaders.source("m.glsl", root=root)
    with pytest.raises(MinwarpError, match="not found"):
        shaders.source("absent.glsl", root=root)


def test_include_cycle_and_missing_version_are_errors(tmp_path):
    root = write(tmp_path, {
        "m.glsl": '#version 430\n#include "a.glsl"\n',
        "a.glsl": '#include "b.glsl"\n',
        "b.glsl": '#include "a.glsl"\n',
        "nov.glsl": "void main() {}\n",
    })
    with pytest.raises(MinwarpError, match="cycle"):
        shaders.source("m.glsl", root=root)
    with pytest.raises(MinwarpError, match="#version"):
        shaders.source("nov.glsl", root=root)


@pytest.mark.parametrize("name", ["request.glsl", "magnification.glsl", "search.glsl", "copy_tiles.glsl",
                                  "shade.glsl", "aggregate.glsl"])
def test_runtime_shaders_resolve(name):
    text = shaders.source(name, {"LOCAL": 64})
    assert text.startswith("#version 430\n#define LOCAL 64\n")
    assert "#include" not in text
