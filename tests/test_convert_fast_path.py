"""Conversion's fast path (issue 14): records read and written straight from the wire equal TFDS's,
the image codec's recipe, units run as pieces write the same bytes, and a run of pieces resumes."""

import hashlib
import os
import threading

import numpy as np
import pytest

from oxe_pipeline import convert
from oxe_pipeline.convert import beam_pipeline, options, pieces, units
from oxe_pipeline.core import schema
from oxe_pipeline.io import example_proto, image_codec, rlds
from oxe_pipeline.synth import samples
from standardizers import registry

BRIDGE = "bridge_dataset"


def _same(a, b, path=""):
    """Equal values of equal types (arrays: dtype, shape, values, writeability)."""
    assert type(a) is type(b), (path, type(a), type(b))
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), path
        assert a.flags.writeable == b.flags.writeable, path
        if a.dtype == object:
            assert all(type(x) is type(y) and x == y for x, y in zip(a.flat, b.flat, strict=True))
        else:
            np.testing.assert_array_equal(a, b, err_msg=path)
    else:
        assert a == b, path


@pytest.mark.parametrize(
    "name", ["fractal20220817_data", BRIDGE, "kuka", "language_table", "berkeley_autolab_ur5"]
)
def test_direct_reader_gives_what_tfds_parses(name, tmp_path):
    src = samples.generate_dataset(name, str(tmp_path), episodes={"train": 2}, length=(3, 6))
    source = rlds.open_source(src)
    parser = rlds.EpisodeParser(source.features)
    assert parser._plan is not None  # the direct reader covers these schemas
    for record in rlds.read_records(source.shards["train"][0].path):
        _same(parser.parse(record), parser._parse_tfds(record))


def _standard_example(layout: schema.StandardLayout, n: int, rng) -> dict:
    steps = {
        "observation": {
            schema.image_key(role): [image_codec.blank_jpeg(size)] * n
            for role, size in layout.image_sizes.items()
        },
        "action": rng.normal(size=(n, 7)).astype(np.float32),
        "language_instruction": ["pick up the cup ☕"] * n,
        "is_first": np.arange(n) == 0,
        "is_last": np.arange(n) == n - 1,
        "is_terminal": np.zeros(n, bool),
        "reward": rng.normal(size=n).astype(np.float32),
        "discount": np.ones(n, np.float32),
    }
    steps["observation"]["proprio"] = [list(r) for r in rng.normal(size=(n, layout.proprio_dim))]
    metadata = {schema.image_flag_key(role): True for role in layout.image_sizes}
    metadata.update(
        has_language=True,
        source_dataset="x",
        source_split="train",
        source_episode="ep#7",
        source_index=-3,
        standardizer="x",
        standardizer_version="1.0.0",
        action_encoding="eef_delta",
    )
    return {"steps": steps, "episode_metadata": metadata}


@pytest.mark.parametrize(
    "sizes", [{"primary": (64, 64)}, {"primary": (256, 256), "wrist": (128, 128)}]
)
def test_direct_writer_gives_tfds_bytes(sizes):
    """Byte for byte TFDS's serialization (map order: "standardizer_version" before
    "standardizer"), Python floats rounded to float32 alike, negative ints, unicode text; what
    TFDS refuses (a float64 array for float32) is refused."""
    layout = schema.StandardLayout(sizes, 5, "eef_delta")
    features = schema.standard_features(layout)
    writer = rlds.EpisodeSerializer(features)
    assert writer._plan is not None
    rng = np.random.default_rng(0)
    for n in (1, 7):
        example = _standard_example(layout, n, rng)
        assert writer.serialize(example) == rlds.serialize_episode(features, example)
    example["steps"]["observation"]["image_primary"] = [
        np.zeros((*sizes["primary"], 3), np.uint8)
    ] * 7
    assert writer.serialize(example) == rlds.serialize_episode(features, example)  # TFDS encodes
    example["steps"]["action"] = example["steps"]["action"].astype(np.float64)
    with pytest.raises(ValueError, match="Dtype float64"):
        writer.serialize(example)


def test_reader_takes_unpacked_lists_and_refuses_garbage():
    from tensorflow_datasets.proto import tf_example_pb2

    ex = tf_example_pb2.Example()
    ex.features.feature["f"].float_list.value.extend([1.5, -2.0])
    ex.features.feature["i"].int64_list.value.extend([3, -4, 2**40])
    ex.features.feature["b"].bytes_list.value.extend([b"x", b""])
    data = ex.SerializeToString()
    got = example_proto.parse_example(data)
    assert got["b"] == (example_proto.BYTES, [b"x", b""])
    assert got["f"][1].tolist() == [1.5, -2.0] and got["i"][1].tolist() == [3, -4, 2**40]
    # the same values unpacked (wire types 5 and 0), as some writers emit them
    unpacked = b"".join(
        [b"\x0a\x01f", b"\x12\x0c\x12\x0a", b"\x0d" + np.float32(1.5).tobytes(), b"\x0d"]
    )
    entry = unpacked + np.float32(-2.0).tobytes()
    record = b"\x0a" + bytes([len(entry) + 2]) + b"\x0a" + bytes([len(entry)]) + entry
    assert example_proto.parse_example(record)["f"][1].tolist() == [1.5, -2.0]
    with pytest.raises(example_proto.ProtoError):
        example_proto.parse_example(data[:-3])


def test_codec_passes_through_shrinks_with_antialiasing_and_refuses_truncation():
    img = np.zeros((256, 320, 3), np.uint8)
    img[::2, ::2] = 255  # a one-pixel checkerboard: aliasing would keep it black and white
    img[1::2, 1::2] = 255
    jpeg = image_codec.encode_jpeg(img)
    out = image_codec.standardize_frame(jpeg, (64, 80))
    assert image_codec.jpeg_size(out) == (64, 80)
    small = image_codec.decode(out).astype(int)
    assert abs(small.mean() - 127) < 12 and small.std() < 12  # an area average: grey
    same = image_codec.standardize_frame(out, (64, 80))
    assert same == out  # a JPEG of the target size passes through byte for byte
    assert image_codec.jpeg_size(image_codec.standardize_frame(jpeg, (300, 300))) == (300, 300)
    for bad in (out[: len(out) // 2], jpeg[:-20], b"\xff\xd8 not a jpeg", b""):
        with pytest.raises(image_codec.ImageDecodeError):
            image_codec.standardize_frame(bad, (64, 80))
    # a frame bound for a quarter of its size decodes at that scale (libjpeg's scaled IDCT)
    flag = image_codec._reduced_flag((480, 640), (120, 160))
    assert (
        flag & ~image_codec._cv2().IMREAD_IGNORE_ORIENTATION
        == image_codec._cv2().IMREAD_REDUCED_COLOR_4
    )


def test_the_codec_recipe_is_part_of_the_fingerprint(tmp_path, monkeypatch):
    src = samples.generate_dataset(BRIDGE, str(tmp_path), episodes={"train": 1}, length=(3, 3))
    std, source = registry.get(BRIDGE), rlds.open_source(src)
    opts = convert.ConvertOptions()
    layout = options.output_layout(std, source, opts)
    before = options.run_fingerprint(std, source, layout, opts)
    monkeypatch.setattr(image_codec, "CODEC_VERSION", "another-recipe")
    assert options.run_fingerprint(std, source, layout, opts) != before


def _digests(path: str) -> dict[str, str]:
    return {
        f: hashlib.sha256(open(os.path.join(path, f), "rb").read()).hexdigest()
        for f in sorted(os.listdir(path))
        if f != "dataset_statistics.json" and f != "oxe_conversion.json"
    }


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> str:
    return samples.generate_dataset(
        BRIDGE, str(tmp_path_factory.mktemp("raw")), episodes={"train": 7, "val": 3}, length=(3, 6)
    )


@pytest.fixture(scope="module")
def whole(raw, tmp_path_factory) -> str:
    """The reference: the in-process DirectRunner, one piece a unit."""
    out = str(tmp_path_factory.mktemp("whole"))
    opts = convert.ConvertOptions(progress=False, episodes_per_shard=5)
    return convert.convert(registry.get(BRIDGE), raw, out, opts).path


THREADS = ("--direct_running_mode=multi_threading", "--direct_num_workers=2")  # in-process:
# several workers (so units run as pieces) whose code the tests can patch


def test_units_run_as_pieces_write_the_same_dataset(raw, whole, tmp_path, monkeypatch):
    monkeypatch.setattr(beam_pipeline, "PIECE_EPISODES", 2)
    planned = []
    real_plan = beam_pipeline.plan_pieces
    monkeypatch.setattr(
        beam_pipeline, "plan_pieces", lambda *a: planned.extend(real_plan(*a)) or planned
    )
    opts = convert.ConvertOptions(progress=False, episodes_per_shard=5, pipeline_args=THREADS)
    result = convert.convert(registry.get(BRIDGE), raw, str(tmp_path), opts)
    assert max(p.count for p in planned) == 3  # units of 5 episodes as pieces of 1, 2 and 2
    assert _digests(result.path) == _digests(whole)
    assert not [f for f in os.listdir(result.path) if ".part-" in f]


def test_the_last_piece_of_a_unit_assembles_it_on_its_worker(raw, whole, tmp_path, monkeypatch):
    monkeypatch.setattr(beam_pipeline, "PIECE_EPISODES", 2)
    assembled = []
    real_concatenate = pieces.tfrecord.concatenate

    def concatenate(path, parts):
        assembled.append((os.path.basename(path), threading.current_thread().name))
        return real_concatenate(path, parts)

    monkeypatch.setattr(pieces.tfrecord, "concatenate", concatenate)
    opts = convert.ConvertOptions(progress=False, episodes_per_shard=5, pipeline_args=THREADS)
    result = convert.convert(registry.get(BRIDGE), raw, str(tmp_path), opts)
    shards = [name for name, _ in assembled]
    assert len(shards) == len(set(shards)) > 0  # each split unit assembled once
    main = threading.main_thread().name
    assert all(thread != main for _, thread in assembled)  # by the workers, not the launcher
    assert _digests(result.path) == _digests(whole)


def test_a_run_of_pieces_resumes_from_its_parts(raw, whole, tmp_path, monkeypatch):
    monkeypatch.setattr(beam_pipeline, "PIECE_EPISODES", 2)
    monkeypatch.setattr(pieces, "_claim", lambda *a: False)  # no worker assembles: the launcher
    real_remaining = pieces.assemble_remaining

    def crash(*args):
        raise RuntimeError("killed before assembling")

    monkeypatch.setattr(beam_pipeline, "assemble_remaining", crash)
    opts = convert.ConvertOptions(progress=False, episodes_per_shard=5, pipeline_args=THREADS)
    with pytest.raises(Exception, match="killed before assembling"):
        convert.convert(registry.get(BRIDGE), raw, str(tmp_path), opts)
    staged = os.path.join(tmp_path, BRIDGE, ".1.0.0.incomplete")
    parts = [f for f in os.listdir(staged) if ".part-" in f and f.endswith(".done.json")]
    assert len(parts) == 5  # every piece of the multi-piece units finished
    shard = next(f for f in os.listdir(staged) if ".part-" in f).split(".part-")[0]
    open(os.path.join(staged, f"{shard}.part-claim"), "w").close()  # a killed run's claim

    converted = []
    monkeypatch.undo()
    monkeypatch.setattr(beam_pipeline, "PIECE_EPISODES", 2)
    assert beam_pipeline.assemble_remaining is real_remaining
    real_convert = units._convert_episodes
    monkeypatch.setattr(
        units, "_convert_episodes", lambda *a: converted.append(a[1]) or real_convert(*a)
    )
    result = convert.convert(registry.get(BRIDGE), raw, str(tmp_path), opts)
    assert converted == []  # nothing converted again: the parts and shards were kept
    assert _digests(result.path) == _digests(whole)
