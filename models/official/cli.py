"""fhtp-import: an official HTT/FHTP checkpoint -> an fhtp run directory that fhtp-export takes."""
from __future__ import annotations

import click

from fhtp.runtime.errors import FhtpCommand, FhtpError

from .labels import LabelFileError, read_label_file, read_name_list
from .layout import RUNTIME_FIELDS


@click.command("fhtp-import", cls=FhtpCommand, interrupted="interrupted; nothing written")
@click.argument("checkpoint", type=click.Path(dir_okay=False, path_type=str))
@click.option("--dataset", required=True, type=click.Choice(["fpha", "h2o"]),
              help="What the checkpoint was trained on: fpha (one hand) or h2o (two hands).")
@click.option("--labels", "labels_path", required=True, type=click.Path(path_type=str),
              help="Action (and object) names: a JSON {actions, objects}, FPHA's action_object_info.txt, "
                   "or a name list (one per line, optionally 'INDEX NAME'; H2O's '0 background' is dropped).")
@click.option("--object-labels", "objects_path", type=click.Path(path_type=str),
              help="Object names as a name list, when --labels is a name list of actions.")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False, path_type=str),
              help="Run directory to write (best.safetensors, config.json, taxonomy.json, import_report.json).")
@click.option("--official-eval", is_flag=True,
              help="Import FHTP as the official evaluation script runs it: the hand type as an auxiliary head "
                   "only (hand_type_feature=aux), the text prior does not reach the action.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help=f"Settings the weights do not fix (the official command line's): {', '.join(RUNTIME_FIELDS)}.")
@click.option("--force", is_flag=True, help="Replace --out if it exists and is not empty.")
def main(checkpoint: str, dataset: str, labels_path: str, objects_path: str | None, out_dir: str,
         official_eval: bool, overrides: tuple[str, ...], force: bool) -> None:
    """Convert CHECKPOINT, a checkpoint of the official HTT or FHTP code, into an fhtp checkpoint.

    Every official tensor is mapped with a shape check (or ignored for a stated reason); if
    anything does not map exactly, nothing is written and the keys are listed.
    """
    from .convert import import_official, write_run_dir

    try:
        names = read_label_file(labels_path)
        objects = names.objects
        if objects_path is not None:
            if objects is not None:
                raise LabelFileError(f"--object-labels {objects_path}: --labels {labels_path} already names the objects")
            objects = read_name_list(objects_path)
        if objects is None:
            raise LabelFileError(f"--labels {labels_path}: a name list gives the actions only; pass the objects with "
                                 f"--object-labels FILE (or use a JSON/FPHA label file)")
        result = import_official(checkpoint, dataset, names.actions, objects, official_eval=official_eval,
                                 overrides=list(overrides), labels_source=f"--labels {labels_path}")
        path = write_run_dir(result, out_dir, force=force)
    except OSError as e:
        raise FhtpError(f"--out {out_dir}: cannot write ({e.strerror or e})") from None
    for line in result.report.summary_lines():
        click.echo(line)
    click.echo(f"wrote {path} (+ config.json, taxonomy.json, import_report.json)")
    click.echo(f"next: fhtp-export {path} --out BUNDLE_DIR")


if __name__ == "__main__":  # pragma: no cover
    main()
