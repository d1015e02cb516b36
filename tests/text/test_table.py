"""The committed instruction-embedding table: against the encoder, lookups, appends, errors."""

import json

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from gr2jax.text import minilm
from gr2jax.text import table as tt


@pytest.fixture(scope="module")
def committed():
    return tt.load_table()


def test_committed_table_holds_every_sim_instruction_and_matches_the_encoder(committed):
    assert set(tt.sim_instructions()) <= set(committed.texts)
    # The package's encoder is the reference: the table must equal its outputs for every row.
    fresh = minilm.embed_sentences(committed.texts, minilm.default_encoder())
    np.testing.assert_allclose(committed.embeddings, fresh, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(committed.embeddings, axis=1), 1.0, atol=1e-5)
    # ... and records the encoder files it came from.
    hashes = tt._encoder_hashes()
    assert committed.meta["encoder_weights_sha256"] == hashes["encoder_weights_sha256"]
    assert committed.meta["encoder_tokenizer_sha256"] == hashes["encoder_tokenizer_sha256"]


def test_lookup_keeps_order_and_repeats(committed):
    a, b = committed.texts[3], committed.texts[0]
    rows = committed.lookup([a, b, a])
    np.testing.assert_array_equal(rows[0], committed.embeddings[3])
    np.testing.assert_array_equal(rows[1], committed.embeddings[0])
    np.testing.assert_array_equal(rows[0], rows[2])


def test_without_the_encoder_texts_come_from_the_table(committed, monkeypatch):
    monkeypatch.setattr(tt, "encoder_available", lambda: False)
    text = committed.texts[5]
    np.testing.assert_array_equal(tt.instruction_embeddings([text])[0], committed.embeddings[5])
    with pytest.raises(tt.TextNotInTableError) as err:
        tt.instruction_embeddings([text, "juggle the three blocks"])
    msg = str(err.value)
    assert "'juggle the three blocks'" in msg and tt.REBUILD_COMMAND in msg


def test_with_the_encoder_any_text_is_computed(committed):
    new = "juggle the three blocks"
    out = tt.instruction_embeddings([committed.texts[0], new])
    np.testing.assert_allclose(out[0], committed.embeddings[0], atol=1e-5)
    np.testing.assert_allclose(out[1], minilm.embed_sentences([new])[0], atol=1e-6)


def test_appending_keeps_old_rows_and_their_order(committed, tmp_path):
    path = tmp_path / "table.safetensors"
    path.write_bytes(tt.DEFAULT_TABLE.read_bytes())
    tt.build_table(path, extra=["put the red block in the bin"])
    grown = tt.load_table(path)
    n = len(committed.texts)
    assert grown.texts[:n] == committed.texts and grown.texts[n:] == [
        "put the red block in the bin"
    ]
    np.testing.assert_allclose(grown.embeddings[:n], committed.embeddings, atol=1e-6)
    assert tt.text_hashes(grown.texts[:n]) == tt.text_hashes(committed.texts)


def test_damaged_tables_are_refused_with_the_rebuild_command(tmp_path):
    missing = tmp_path / "none.safetensors"
    with pytest.raises(tt.TableError, match="does not exist"):
        tt.load_table(missing)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a table")
    with pytest.raises(tt.TableError, match=tt.REBUILD_COMMAND):
        tt.load_table(garbage)
    # A text edited in the file without its hash: refused, naming the text.
    src = load_file(str(tt.DEFAULT_TABLE))
    meta = dict(tt.load_table().meta)
    texts = json.loads(meta["texts"])
    texts[0] = "open the drawer please"
    meta["texts"] = json.dumps(texts)
    forged = tmp_path / "forged.safetensors"
    save_file(src, str(forged), metadata=meta)
    with pytest.raises(tt.TableError, match="open the drawer please"):
        tt.load_table(forged)


def test_cli_check_and_bad_argument(capsys, script):
    cli = script("experiments/instruction_table.py")
    assert cli.main(["check=true"]) == 0
    assert "largest difference" in capsys.readouterr().out
    assert cli.main(["--check"]) == 0  # the flag it took before key=value options
    assert "largest difference" in capsys.readouterr().out
    assert cli.main(["frobnicate=1"]) == 2
    assert "unknown option 'frobnicate'" in capsys.readouterr().err
    assert cli._key_values(["add=a, b", "--add", "c", "out=t"]) == (["out=t"], ("a, b", "c"))
