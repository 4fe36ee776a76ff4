"""Text encoders: the default is a real pretrained encoder that runs offline; embeddings are
cached per distinct instruction."""

import os
import subprocess
import sys

import numpy as np
import pytest

from octo_train import text


def test_use_runs_offline_and_is_a_real_sentence_encoder():
    """In a process with no network (proxies pointed nowhere, hub offline), the default encoder
    loads its bundled weights and separates meanings: paraphrases are closer than unrelated
    instructions."""
    code = (
        "import numpy as np\n"
        "from octo_train.text import text_encoder\n"
        "enc = text_encoder('use')\n"
        "e = enc(['pick up the red block', 'grab the red cube', 'open the top drawer'])\n"
        "e = e / np.linalg.norm(e, axis=1, keepdims=True)\n"
        "print(enc.dim, float(e[0] @ e[1]), float(e[0] @ e[2]))\n"
    )
    env = dict(
        os.environ,
        HF_HUB_OFFLINE="1",
        TRANSFORMERS_OFFLINE="1",
        HTTP_PROXY="http://127.0.0.1:9",
        HTTPS_PROXY="http://127.0.0.1:9",
        NO_PROXY="",
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    dim, paraphrase, unrelated = out.stdout.split()
    assert int(dim) == 512 and float(paraphrase) > float(unrelated) + 0.1


def test_each_distinct_instruction_is_embedded_once():
    enc = text.text_encoder("hash")
    calls = []
    real = enc._encode
    enc._encode = lambda texts: calls.append(list(texts)) or real(texts)
    batch = ["pick up the red block"] * 500 + ["", "open the drawer"] * 100
    first = enc(batch)
    again = enc(batch[::-1])
    assert calls == [["open the drawer", "pick up the red block"]]  # once each, "" never
    assert enc.cache_size == 2 and first.shape == (700, enc.dim)
    np.testing.assert_array_equal(first[0], again[-1])
    assert not first[500].any()  # no instruction: zeros (the pad mask marks it missing)


def test_unknown_encoder_is_named():
    with pytest.raises(ValueError, match="t5"):
        text.text_encoder("bert")
