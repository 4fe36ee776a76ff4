import os

import pytest

from oxe_pipeline.io import tfrecord


def test_roundtrip_and_ranges(tmp_path):
    path = str(tmp_path / "x.tfrecord")
    records = [os.urandom(n) for n in (0, 1, 100, 5000)]
    size = tfrecord.write_records_atomically(path, records)
    assert size == os.path.getsize(path)
    assert list(tfrecord.read_records(path)) == records
    assert list(tfrecord.read_records(path, 1, 3)) == records[1:3]
    assert tfrecord.count_records(path) == 4
    assert not [f for f in os.listdir(tmp_path) if ".tmp-" in f]


def test_known_crc_matches_tensorflow_framing():
    # masked CRC32C of b"" and the framing of a one-byte record, as TensorFlow writes them
    assert tfrecord.masked_crc(b"") == 0xA282EAD8
    framed = tfrecord.encode_record(b"a")
    assert framed[:8] == (1).to_bytes(8, "little") and len(framed) == 8 + 4 + 1 + 4


def test_corrupt_record_is_detected_with_its_index(tmp_path):
    path = str(tmp_path / "x.tfrecord")
    tfrecord.write_records_atomically(path, [b"first", b"second record", b"third"])
    data = bytearray(open(path, "rb").read())
    second_start = 16 + len(b"first")
    data[second_start + 12 + 2] ^= 0xFF  # flip a byte inside record 1's data
    open(path, "wb").write(bytes(data))
    with pytest.raises(tfrecord.CorruptRecordError) as err:
        list(tfrecord.read_records(path))
    assert err.value.index == 1 and "CRC" in err.value.reason


def test_truncated_file_is_detected(tmp_path):
    path = str(tmp_path / "x.tfrecord")
    tfrecord.write_records_atomically(path, [b"a" * 100, b"b" * 100])
    with open(path, "r+b") as f:
        f.truncate(os.path.getsize(path) - 10)
    with pytest.raises(tfrecord.CorruptRecordError) as err:
        list(tfrecord.read_records(path))
    assert err.value.index == 1 and "truncated" in err.value.reason


def test_failed_write_leaves_nothing(tmp_path):
    path = str(tmp_path / "x.tfrecord")

    def records():
        yield b"ok"
        raise OSError("disk full")

    with pytest.raises(OSError):
        tfrecord.write_records_atomically(path, records())
    assert os.listdir(tmp_path) == []
