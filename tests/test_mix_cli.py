"""`oxe mix build` and `oxe mix sample` from the command line."""

import json

from oxe_cli import oxe


def test_build_then_sample_with_a_grid(mixed_data_dir, tmp_path):
    manifest = tmp_path / "m.json"
    args = ["mix", "build", "rtx", "--data-dir", mixed_data_dir, "--out", str(manifest)]
    args += ["--set", "shuffle_buffer=200", "--set", 'image_sizes={"primary": 64, "wrist": 32}']
    out = oxe(*args)  # rtx names kuka, which the data dir lacks: an error naming it
    assert out.returncode == 2 and "kuka" in out.stderr and "--allow-missing" in out.stderr
    assert not manifest.exists()
    out = oxe(*args, "--allow-missing")
    assert out.returncode == 0, out.stderr
    assert "excluded kuka" in out.stdout and "bridge_dataset" in out.stdout
    m = json.loads(manifest.read_text())
    assert {d["name"] for d in m["datasets"]} == {
        "fractal20220817_data",
        "bridge_dataset",
        "taco_play",
    }
    assert m["stream"]["shuffle_buffer"] == 200 and sum(d["weight"] for d in m["datasets"]) == 1.0
    grid = tmp_path / "grid.png"
    out = oxe("mix", "sample", str(manifest), "--batches", "20", "--save-grid", str(grid))
    assert out.returncode == 0, out.stderr
    assert "samples/s" in out.stdout and "peak RSS" in out.stdout and "realized" in out.stdout
    assert grid.read_bytes()[:4] == b"\x89PNG"


def test_build_errors(tmp_path):
    build = ["mix", "build", "rtx", "--data-dir", str(tmp_path), "--out", str(tmp_path / "m.json")]
    out = oxe(*build)
    assert out.returncode == 2 and "11 of its datasets are not in" in out.stderr  # all of rtx
    for name in ("fractal20220817_data", "bridge_dataset", "taco_play", "kuka"):
        assert name in out.stderr
    out = oxe(*build, "--allow-missing")
    assert out.returncode == 2 and "no dataset left to train on" in out.stderr
    out = oxe(*build, "--set", "windw=3")
    assert out.returncode == 2 and "did you mean 'window'" in out.stderr


def test_build_and_sample_print_json(mixed_data_dir, tmp_path):
    manifest = tmp_path / "m.json"
    settings = ("shuffle_buffer=100", 'image_sizes={"primary": 32, "wrist": 16}')
    sets = [arg for item in settings for arg in ("--set", item)]
    out = oxe(
        "mix",
        "build",
        "rtx",
        "--data-dir",
        mixed_data_dir,
        "--out",
        str(manifest),
        *sets,
        "--allow-missing",
        "--json",
    )
    assert out.returncode == 0, out.stderr
    built = json.loads(out.stdout)
    assert built["manifest"] == str(manifest)
    assert {d["name"] for d in built["datasets"]} == {
        "fractal20220817_data",
        "bridge_dataset",
        "taco_play",
    }
    assert "kuka" in {e["name"] for e in built["excluded"]}
    assert abs(sum(d["weight"] for d in built["datasets"]) - 1.0) < 1e-9
    out = oxe("mix", "sample", str(manifest), "--batches", "5", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)  # nothing but JSON on stdout
    assert report["batches"] == 5 and report["samples"] == 5 * 8
    assert report["samples_per_s"] > 0 and report["peak_rss_mb"] > 0
    names = {s["name"] for s in report["shares"]}
    assert names == {d["name"] for d in built["datasets"]}
    assert abs(sum(s["realized"] for s in report["shares"]) - 1.0) < 1e-9


def test_the_stream_defaults_to_the_stored_size_and_warns_when_it_would_upsample(
    mixed_data_dir, tmp_path
):
    """The mixed data dir stores every primary camera at 64x64 and every wrist at 32x32: a
    mixture that names no image_sizes streams them as stored (not at the 256x256 default);
    one that asks for 128x128 is warned, per dataset, that the stream would upsample."""
    from oxe_pipeline.stream import manifest

    plain = tmp_path / "plain.toml"
    plain.write_text('name = "plain"\n[[datasets]]\nname = "bridge_dataset"\n')
    m = manifest.build_manifest(str(plain), mixed_data_dir)
    assert m["stream"]["image_sizes"] == {"primary": [64, 64], "wrist": [32, 32]}
    assert m["warnings"] == []
    big = tmp_path / "big.toml"
    big.write_text(
        'name = "big"\n[[datasets]]\nname = "bridge_dataset"\n[[datasets]]\nname = "taco_play"\n'
        "[stream]\nimage_sizes = {primary = [128, 128]}\n"
    )
    out = oxe("mix", "build", str(big), "--data-dir", mixed_data_dir, "--out", str(tmp_path / "m"))
    assert out.returncode == 0, out.stderr
    warned = [line for line in out.stderr.splitlines() if "upsampled" in line]
    assert len(warned) == 2 and "stored at 64x64" in warned[0] and "128x128" in warned[0]
