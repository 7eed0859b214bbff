"""Result files: written where asked, folders made, and they reload to what was written."""

import json

from lerobot_evoscene.tools.result_file import write_json


def test_write_json_makes_folders_and_reloads(tmp_path):
    result = {"success": [True, False], "pc": 50.0, "nested": {"n": 2}}
    path = write_json(tmp_path / "a" / "b" / "result.json", result)
    assert path == tmp_path / "a" / "b" / "result.json"
    text = path.read_text()
    assert text.endswith("}\n") and json.loads(text) == result
    write_json(path, {"pc": 75.0})  # rewriting replaces, never appends
    assert json.loads(path.read_text()) == {"pc": 75.0}
