import json
from pathlib import Path

import pytest

from hahoi_batch import layout
from hahoi_batch.corpus import Corpus, CorpusError, enumerate_corpus, make_id


def _touch(p, text="x"):
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def test_directory_sidecars_and_ids(tmp_path):
    _touch(tmp_path / "c" / "b.mp4")
    _touch(tmp_path / "c" / "sub" / "a clip.MOV")
    _touch(tmp_path / "c" / "sub" / "a clip.MOV.json", json.dumps({"sequence_id": "explicit"}))
    _touch(tmp_path / "c" / "s.synth.json", "{}")
    _touch(tmp_path / "c" / "notes.txt")
    _touch(tmp_path / "c" / ".hidden" / "x.mp4")
    items = enumerate_corpus(Corpus(inputs=[str(tmp_path / "c")]))
    assert [i.sequence_id for i in items] == ["b", "explicit", "s"]
    assert items[1].sidecar.endswith("a clip.MOV.json") and items[2].kind == "synth"
    assert make_id("sub/dir/a clip.mp4") == "sub--dir--a_clip"


def test_ids_of_unicode_names_and_of_names_differing_in_extension(tmp_path):
    for name in ("日本語の動画.mp4", "中文视频.mp4", "café.mp4", "cafe.mp4", "clip.mp4", "clip.mov", "a b.mp4", "a_b.mp4"):
        _touch(tmp_path / "c" / name)
    ids = {Path(i.uri).name: i.sequence_id for i in enumerate_corpus(Corpus(inputs=[str(tmp_path / "c")]))}
    assert len(set(ids.values())) == 8  # every input its own sequence, the job goes on
    assert ids["cafe.mp4"] == "cafe" and ids["café.mp4"].startswith("caf-")  # non-ASCII: the path's hash
    assert ids["日本語の動画.mp4"].startswith("u-") and ids["中文视频.mp4"].startswith("u-")
    assert ids["clip.mp4"].startswith("clip-") and ids["clip.mov"].startswith("clip-")  # both, so neither depends on the other's order
    assert ids["a b.mp4"].startswith("a_b-") and ids["a_b.mp4"].startswith("a_b-")
    again = {Path(i.uri).name: i.sequence_id for i in enumerate_corpus(Corpus(inputs=[str(tmp_path / "c")]))}
    assert again == ids
    assert all(layout.is_sequence_id(s) for s in ids.values())


def test_glob_and_file_uri(tmp_path):
    _touch(tmp_path / "v" / "one.mp4")
    _touch(tmp_path / "v" / "two.mp4")
    items = enumerate_corpus(
        Corpus(inputs=[f"{tmp_path}/v/t*.mp4", f"file://{tmp_path}/v/one.mp4"])
    )
    assert [i.sequence_id for i in items] == ["one", "two"]


def test_manifest_and_escape(tmp_path):
    _touch(tmp_path / "m" / "clips" / "a.mp4")
    _touch(tmp_path / "m" / "list.txt", "# corpus\nclips/a.mp4\n")
    assert [
        i.sequence_id for i in enumerate_corpus(Corpus(inputs=[str(tmp_path / "m" / "list.txt")]))
    ] == ["clips--a"]
    _touch(tmp_path / "m" / "bad.txt", "clips/a.mp4\n../../etc/passwd\n")
    with pytest.raises(
        CorpusError, match=r"bad.txt:2: entry '../../etc/passwd' escapes the manifest's directory"
    ):
        enumerate_corpus(Corpus(inputs=[str(tmp_path / "m" / "bad.txt")]))
    _touch(tmp_path / "m" / "bad.jsonl", '{"uri": "clips/a.mp4"}\nnot json\n')
    with pytest.raises(CorpusError, match="bad.jsonl:2: expected a JSON object"):
        enumerate_corpus(Corpus(inputs=[str(tmp_path / "m" / "bad.jsonl")]))


def test_missing_input_and_duplicates(tmp_path):
    with pytest.raises(CorpusError, match="no such file or directory"):
        enumerate_corpus(Corpus(inputs=[str(tmp_path / "nope")]))
    _touch(tmp_path / "a" / "x.mp4")
    _touch(tmp_path / "b" / "x.mp4")
    with pytest.raises(CorpusError, match="two corpus inputs map to sequence id 'x'"):
        enumerate_corpus(Corpus(inputs=[str(tmp_path / "a"), str(tmp_path / "b")]))
    (tmp_path / "empty").mkdir()
    with pytest.raises(CorpusError, match="no inputs found"):
        enumerate_corpus(Corpus(inputs=[str(tmp_path / "empty")]))
