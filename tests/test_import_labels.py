"""Label files for fhtp-import: JSON, FPHA's action_object_info.txt, and name lists such as H2O's."""
import json

import pytest

from fhtp.models.official import LabelFileError, read_label_file, read_name_list

FPHA_INFO = """action_id action_name object_name object_pose scenario
1 open_juice_bottle juice_bottle 1 kitchen
2 close_juice_bottle juice_bottle 1 kitchen
3 pour_juice_bottle juice_bottle 1 kitchen
4 open_peanut_butter peanut_butter 1 kitchen
5 charge_cell_phone cell_phone 0 office
"""

H2O_ACTIONS = """0 background
1 grab book
2 grab espresso
3 place book
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_fpha_action_object_info_gives_actions_and_objects_in_order_of_first_appearance(tmp_path):
    names = read_label_file(write(tmp_path, "action_object_info.txt", FPHA_INFO))
    assert names.format == "fpha-action-object-info"
    assert names.actions == ["open_juice_bottle", "close_juice_bottle", "pour_juice_bottle", "open_peanut_butter",
                             "charge_cell_phone"]
    assert names.objects == ["juice_bottle", "peanut_butter", "cell_phone"]


def test_an_indexed_name_list_drops_h2o_background_class(tmp_path):
    names = read_label_file(write(tmp_path, "actions.txt", H2O_ACTIONS))
    assert names.format == "name-list" and names.objects is None
    assert names.actions == ["grab book", "grab espresso", "place book"]


def test_a_plain_name_list_keeps_every_line_in_order(tmp_path):
    path = write(tmp_path, "objects.txt", "# objects\nbook\n\nespresso cup\n")
    assert read_name_list(path) == ["book", "espresso cup"]


def test_indices_order_the_names(tmp_path):
    assert read_name_list(write(tmp_path, "o.txt", "2 milk\n1 book\n3 cocoa\n")) == ["book", "milk", "cocoa"]


def test_json_gives_actions_and_objects(tmp_path):
    path = write(tmp_path, "labels.json", json.dumps({"actions": ["a", "b"], "objects": ["x"]}))
    names = read_label_file(path)
    assert (names.actions, names.objects, names.format) == (["a", "b"], ["x"], "json")


@pytest.mark.parametrize("name, text, message", [
    ("l.json", "{not json", "not valid JSON"),
    ("l.json", json.dumps({"actions": ["a"], "objects": []}), "'objects' must be a non-empty list"),
    ("l.json", json.dumps({"actions": ["a"], "objects": ["x"], "verbs": []}), "unknown key"),
    ("l.txt", "", "lists no names"),
    ("l.txt", "1 a\n1 b\n", "index 1 is used twice"),
    ("l.txt", "1 a\n3 b\n", "not consecutive"),
])
def test_malformed_label_files_give_one_line_errors_naming_the_file(tmp_path, name, text, message):
    path = write(tmp_path, name, text)
    with pytest.raises(LabelFileError, match=message) as err:
        read_label_file(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_missing_label_file_is_named(tmp_path):
    with pytest.raises(LabelFileError, match=r"--labels .*absent.json: file not found"):
        read_label_file(tmp_path / "absent.json")
