"""Import checkpoints of the official HTT and FHTP code (fhtp-import).

  layout   the official key layout, variant detection, the config, the key map and fusion fold
  clip     the hand-type text table rebuilt from the checkpoint's clip_model.* weights
  labels   action/object names from JSON, FPHA's action_object_info.txt or name lists
  convert  import_official() and write_run_dir()
  cli      the fhtp-import command

Pickles are read only through fhtp.models.safe_unpickle.
"""
from .convert import ImportReport, ImportResult, convert_official_state, import_official, official_taxonomy, read_official_state, write_run_dir
from .labels import LabelFileError, LabelNames, read_label_file, read_name_list
from .layout import OFFICIAL_HAND_TYPES, RUNTIME_FIELDS, OfficialImportError, OfficialLayout, detect_layout

__all__ = ["ImportReport", "ImportResult", "convert_official_state", "import_official", "official_taxonomy", "read_official_state", "write_run_dir",
           "LabelFileError", "LabelNames", "read_label_file", "read_name_list", "OFFICIAL_HAND_TYPES", "RUNTIME_FIELDS",
           "OfficialImportError", "OfficialLayout", "detect_layout"]
