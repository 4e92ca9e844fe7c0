"""The hand-type taxonomy file and its loader."""
import json

import pytest

from fhtp.models.taxonomy import TaxonomyError, load_taxonomy

PAPER_NAMES = ["Invisible", "Relaxed Hand", "Open Hand", "Fist", "Thumb Up", "Large Diameter", "Disk Grip",
               "Thumb Tucked", "Parallel Extension", "Tripod", "Dynamic Tripod", "Index Finger", "Poking",
               "Extended Index Curl", "Dynamic Flatten", "Hand Clench", "Tip Pinch"]
OFFICIAL_NAMES = ["No hand", "large diameter", "medium wrap", "adducted thumb", "prismatic finger", "pinch",
                  "precision disc", "tripod", "fixed hook", "index finger", "extension type", "writing tripod",
                  "parallel extension", "abduction grip", "lateral tripod", "quadpod", "stick", "pincer",
                  "flattened palm", "thumb in", "curl index finger", "spray", "fist", "bend index finger"]


def test_default_taxonomy_has_31_described_types_in_the_hierarchy():
    tax = load_taxonomy()
    assert len(tax) == 31 and len(set(tax.names)) == 31
    assert "reconstructed" in tax.note
    for t in tax.types:
        assert t.description, t.name
        assert t.path[0] in ("Isolated", "Interaction")
        if t.path[:2] == ("Interaction", "Grasp"):
            assert t.path[2] in ("Power", "Intermediate", "Precision") and t.path[3] in ("Circular", "Prismatic")
        if t.path[:2] == ("Interaction", "Control"):
            assert t.path[2] in ("Non-Deformable", "Deformable")


def test_every_paper_and_official_name_resolves():
    tax = load_taxonomy()
    for name in PAPER_NAMES + OFFICIAL_NAMES:
        tax.index(name)
    assert tax.index("No hand") == tax.invisible_index == tax.index("invisible")
    assert tax.index("pinch") == tax.index("Tip Pinch")
    assert tax.get("Dynamic Tripod").dynamic and not tax.get("Tripod").dynamic


def test_unknown_name_is_an_error_naming_it():
    with pytest.raises(TaxonomyError, match="Moon Grip"):
        load_taxonomy().index("Moon Grip")


def test_a_users_taxonomy_file_replaces_the_default(tmp_path):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps({"name": "mine", "types": [{"name": "Hold", "description": "holds"},
                                                          {"name": "Push", "aliases": ["press"]}]}))
    tax = load_taxonomy(path)
    assert tax.names == ["Hold", "Push"] and tax.index("press") == 1 and tax.invisible_index is None


@pytest.mark.parametrize("content, message", [
    ("not json", "not a readable JSON"),
    ('{"types": []}', "no hand types"),
    ('{"types": [{"name": "A"}, {"name": "a"}]}', "used twice"),
    ('{"types": [{"label": "A"}]}', "malformed"),
])
def test_malformed_taxonomy_files_are_refused(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(TaxonomyError, match=message):
        load_taxonomy(path)
    with pytest.raises(TaxonomyError, match="not found"):
        load_taxonomy(tmp_path / "absent.json")
