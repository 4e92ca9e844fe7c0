"""fhtp-synth's driver: subjects x actions x sequences, simulated, rendered and written in
the FPHA or H2O on-disk layout, with hand-type labels in both formats and a summary.

Determinism: every sequence draws from its own generator seeded by (seed, subject,
action, sequence), every subject from (seed, subject), so the same seed writes the same
bytes whatever the number of workers, and a different seed different ones. Nothing
time-dependent is written into the tree.

The tree is written into `<out>.partial` and renamed to `<out>` when it is whole. There each
finished sequence leaves a record of its result (RESUME_DIR), so that a generation cut short
(a session's end, Ctrl-C) continues from its finished sequences (generate(resume=True),
fhtp-synth --resume) and writes the bytes an uninterrupted run writes.
"""
from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from fhtp.models.taxonomy import INVISIBLE, load_taxonomy
from fhtp.runtime.errors import FhtpError

from .. import fpha, h2o
from ..hand_type_labels import runs, write_plain, write_range_csvs
from .actions import ACTION_BY_NAME, ACTIONS, ActionSpec, object_names
from .render import SequenceRenderer
from .scene import FPS, SKIN_TONES, SequenceSim, Subject, simulate_sequence

FORMATS = ("fpha", "h2o")
H2O_SCENES = ("h1", "h2", "k1", "k2", "o1", "o2")
SUMMARY_JSON = "synth_summary.json"
SUMMARY_MD = "synth_summary.md"
HAND_TYPES_PLAIN = "hand_types"
HAND_TYPES_CSV = "hand_types_csv"
RESUME_DIR = ".fhtp-synth-resume"  # in <out>.partial: the settings and each finished sequence's result
SETTINGS_JSON = "settings.json"
VISIBLE_JOINTS_MIN = 4  # fewer joints in view and unoccluded: the hand type is Invisible
SCENARIOS = {"juice_bottle": "kitchen", "milk_carton": "kitchen", "soda_can": "kitchen", "mug": "kitchen", "sponge": "kitchen",
             "ball": "social", "card": "social", "pen": "office", "spray_bottle": "house", "jar": "kitchen", "phone": "office"}


class SynthError(FhtpError, ValueError):
    """A generation option is invalid or the output folder cannot be used."""


@dataclass(frozen=True)
class SynthConfig:
    format: str = "fpha"
    out: str = "synth"
    subjects: int = 6
    test_subjects: int | None = None  # None: about a third (FPHA) or a quarter (H2O) of the subjects
    val_subjects: int | None = None  # None: 1 when at least 2 subjects are left for training, else 0
    # More training subjects, numbered after the `subjects` (7, 8, ... for 6): the validation
    # and test subjects, and every sequence of subjects 1..subjects, stay byte-identical.
    extra_train_subjects: int = 0
    sequences_per_action: int = 4
    seed: int = 0
    frame_size: tuple[int, int] | None = None  # None: the dataset's native size
    actions: tuple[str, ...] | None = None  # a subset of ACTIONS by name
    duration_scale: float = 1.0  # <1: shorter sequences (tests)
    # (subject, tone) pairs: these subjects' skin in SKIN_TONES[tone], every other draw unchanged
    # (a probe of how a model copes with one tone, e.g. a test subject in another tone)
    skin_tones: tuple[tuple[int, int], ...] = ()
    jpeg_quality: int = 90
    workers: int = 1

    def validate(self) -> "SynthConfig":
        if self.format not in FORMATS:
            raise SynthError(f"--format {self.format!r}: choose fpha or h2o")
        if self.subjects < 2:
            raise SynthError(f"--subjects {self.subjects}: need at least 2 (training and held-out test subjects)")
        nt = self.num_test_subjects
        if not 1 <= nt < self.subjects:
            raise SynthError(f"--test-subjects {nt}: must be between 1 and subjects - 1 ({self.subjects - 1})")
        nv = self.num_val_subjects
        if not 0 <= nv <= self.subjects - nt - 1:
            raise SynthError(f"--val-subjects {nv}: must be between 0 and subjects - test subjects - 1 "
                             f"({self.subjects - nt - 1}): at least one subject must stay for training")
        if self.extra_train_subjects < 0:
            raise SynthError(f"--extra-train-subjects {self.extra_train_subjects}: must be 0 or more")
        for subject, tone in self.skin_tones:
            if not 1 <= subject <= self.all_subjects:
                raise SynthError(f"--skin-tone {subject}={tone}: subject {subject} is not one of 1..{self.all_subjects}")
            if not 0 <= tone < len(SKIN_TONES):
                raise SynthError(f"--skin-tone {subject}={tone}: tone must be 0 (lightest) .. {len(SKIN_TONES) - 1} (darkest)")
        if len({subject for subject, _ in self.skin_tones}) != len(self.skin_tones):
            raise SynthError("--skin-tone: a subject is given more than once")
        if self.sequences_per_action < 1:
            raise SynthError("--sequences-per-action must be at least 1")
        if self.frame_size is not None and (self.frame_size[0] < 32 or self.frame_size[1] < 32):
            raise SynthError(f"--frame-size {self.frame_size[0]}x{self.frame_size[1]}: at least 32x32")
        for a in self.actions or ():
            if a not in ACTION_BY_NAME:
                raise SynthError(f"--actions: unknown action {a!r}; known: {', '.join(ACTION_BY_NAME)}")
        if not 0.1 <= self.duration_scale <= 4.0:
            raise SynthError("--duration-scale must be between 0.1 and 4")
        if not 1 <= self.jpeg_quality <= 100:
            raise SynthError("--jpeg-quality must be 1..100")
        return self

    @property
    def num_test_subjects(self) -> int:
        if self.test_subjects is not None:
            return self.test_subjects
        return max(1, self.subjects // 3) if self.format == "fpha" else max(1, round(self.subjects / 4))

    @property
    def num_val_subjects(self) -> int:
        if self.val_subjects is not None:
            return self.val_subjects
        return 1 if self.subjects - self.num_test_subjects >= 2 else 0

    @property
    def val_subject_ids(self) -> list[int]:
        """The validation subjects: the ones just before the test subjects."""
        test_from = self.subjects - self.num_test_subjects + 1
        return list(range(test_from - self.num_val_subjects, test_from))

    @property
    def all_subjects(self) -> int:
        """Subjects in the tree: the benchmark's, then the extra training ones."""
        return self.subjects + self.extra_train_subjects

    @property
    def action_specs(self) -> tuple[ActionSpec, ...]:
        return tuple(ACTION_BY_NAME[a] for a in self.actions) if self.actions else ACTIONS

    @property
    def native(self) -> dict:
        return fpha.INTRINSICS if self.format == "fpha" else h2o.INTRINSICS

    @property
    def size(self) -> tuple[int, int]:
        return self.frame_size or (self.native["width"], self.native["height"])


@dataclass(frozen=True)
class Job:
    subject: int  # 1-based
    action: int  # index into the config's actions
    index: int  # 0-based within (subject, action)


@dataclass
class SeqResult:
    rel: str  # the sequence path inside the layout
    subject: int
    action: int
    row: str  # FPHA: action name; H2O: scene (the range CSV's row)
    column: str  # the sequence name (the CSV's column)
    num_frames: int
    types: dict  # hand -> list of names per frame (None: not annotated)
    segment: tuple[int, int] = (0, 0)  # the action's frames (H2O start_act, end_act)
    extra: dict = field(default_factory=dict)


def intrinsics_matrix(native: dict, size: tuple[int, int]) -> np.ndarray:
    sx, sy = size[0] / native["width"], size[1] / native["height"]
    return np.array([[native["fx"] * sx, 0, native["cx"] * sx], [0, native["fy"] * sy, native["cy"] * sy], [0, 0, 1.0]])


def skin_tone_for(seed: int, index: int) -> int:
    """Which of SKIN_TONES subject `index` (1-based) has: every run of len(SKIN_TONES) subjects
    (1-6, 7-12, ...) has each tone once, in an order drawn from the seed. Drawn independently,
    seed 0's 12 subjects had none of the darkest tone, and a model trained on them lost the
    hands of that tone (README, "Data")."""
    block, position = divmod(index - 1, len(SKIN_TONES))
    return int(np.random.default_rng([seed, block, 4099]).permutation(len(SKIN_TONES))[position])


def subject_for(seed: int, index: int, skin_tone: int | None = None) -> Subject:
    """Subject `index` of the seed; skin_tone (an index into SKIN_TONES) overrides its tone alone."""
    tone = skin_tone_for(seed, index) if skin_tone is None else skin_tone
    return Subject.sample(index, np.random.default_rng([seed, index, 7919]), tone)


def sequence_rng(cfg: SynthConfig, job: Job) -> np.random.Generator:
    action_id = ACTIONS.index(cfg.action_specs[job.action])  # stable across --actions subsets
    return np.random.default_rng([cfg.seed, job.subject, action_id, job.index, 31])


def simulate(cfg: SynthConfig, job: Job) -> tuple[SequenceSim, np.random.Generator]:
    rng = sequence_rng(cfg, job)
    subject = subject_for(cfg.seed, job.subject, dict(cfg.skin_tones).get(job.subject))
    if cfg.duration_scale != 1.0:
        subject = Subject(subject.index, subject.shape, subject.skin, subject.sleeve, subject.speed / cfg.duration_scale,
                          subject.style, subject.camera_offset)
    sim = simulate_sequence(cfg.action_specs[job.action], subject, rng)
    return sim, rng


def visibility(sim: SequenceSim, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(T, 2) bool: is each hand in view (enough joints inside the image, in front of the
    camera and not hidden behind the object)? Decided at the native size."""
    W, H = size
    T = sim.num_frames
    out = np.zeros((T, 2), bool)
    o = sim.obj
    for h, hand in enumerate(sim.hands):
        if not hand.present:
            continue
        pc = sim.camera.to_camera(hand.joints_w)  # (T, 21, 3)
        z = pc[..., 2]
        zs = np.maximum(z, 1e-6)
        u = K[0, 0] * pc[..., 0] / zs + K[0, 2]
        v = K[1, 1] * pc[..., 1] / zs + K[1, 2]
        inside = (z > 0.05) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        # Hidden behind the object: inside its image footprint and farther than its centre.
        centre_c = sim.camera.to_camera((o.pos + o.rot @ np.array([0, 0, o.inst.height_m / 2]))[:, None])[:, 0]
        zc = np.maximum(centre_c[:, 2], 1e-6)
        cu = K[0, 0] * centre_c[:, 0] / zc + K[0, 2]
        cv_ = K[1, 1] * centre_c[:, 1] / zc + K[1, 2]
        rad = K[0, 0] * max(o.inst.footprint_m, o.inst.height_m / 2) * 0.8 / zc
        behind = (np.hypot(u - cu[:, None], v - cv_[:, None]) < rad[:, None]) & (z > centre_c[:, 2:3] + o.inst.footprint_m * 0.5)
        out[:, h] = (inside & ~behind).sum(axis=1) >= VISIBLE_JOINTS_MIN
    return out


def final_types(sim: SequenceSim, visible: np.ndarray) -> dict[str, list[str]]:
    out = {}
    for h, name in enumerate(("left", "right")):
        out[name] = [t if visible[f, h] else INVISIBLE for f, t in enumerate(sim.hands[h].types)]
    return out


def _imwrite(path: Path, rgb: np.ndarray, params: list[int]) -> None:
    ok, buf = cv2.imencode(path.suffix, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise SynthError(f"{path}: could not encode the frame")
    path.write_bytes(buf.tobytes())


def render_job(args: tuple[SynthConfig, Job, str]) -> SeqResult:
    """Simulate, render and write one sequence into the tree at out (worker entry point)."""
    cfg, job, out = args
    out = Path(out)
    sim, rng = simulate(cfg, job)
    action = cfg.action_specs[job.action]
    native = cfg.native
    W, H = cfg.size
    K_out = intrinsics_matrix(native, (W, H))
    K_nat = intrinsics_matrix(native, (native["width"], native["height"]))
    vis = visibility(sim, K_nat, (native["width"], native["height"]))
    types = final_types(sim, vis)
    tex_seed = [cfg.seed, job.subject, 104729]
    if cfg.format == "h2o":
        scene = H2O_SCENES[int(rng.integers(len(H2O_SCENES)))]
        tex_rng = np.random.default_rng(tex_seed + [H2O_SCENES.index(scene)])
    else:
        scene = None
        tex_rng = None
    renderer = SequenceRenderer(sim, K_out, W, H, rng, texture_rng=tex_rng)
    cam = sim.camera.to_camera(np.stack([sim.hands[0].joints_w, sim.hands[1].joints_w], axis=1))  # (T, 2, 21, 3)
    T = sim.num_frames
    if cfg.format == "fpha":
        rel = f"Subject_{job.subject}/{action.name}/{job.index + 1}"
        color = out / fpha.VIDEO_DIR / rel / "color"
        color.mkdir(parents=True, exist_ok=True)
        params = [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality]
        for f in range(T):
            _imwrite(color / f"color_{f:04d}.jpeg", renderer.render(f), params)
        world = fpha.camera_m_to_world_mm(cam[:, 1])[:, fpha.TO_FPHA]
        skel = out / fpha.POSE_DIR / rel / "skeleton.txt"
        skel.parent.mkdir(parents=True, exist_ok=True)
        skel.write_text("".join(fpha.format_skeleton_line(f, world[f]) + "\n" for f in range(T)), encoding="utf-8")
        return SeqResult(rel, job.subject, job.action, action.name, str(job.index + 1), T, {"right": types["right"]})
    # H2O: the recording has some background frames around the action segment.
    P = {n: (a, b) for n, a, b in sim.phases}
    start_act = max(0, P["reach"][0] - int(rng.integers(0, 4)))
    end_act = min(T - 1, P["open"][1] + int(rng.integers(0, 6)))
    rel_scene = f"subject{job.subject}/{scene}"
    folder = _write_h2o_sequence(cfg, job, out, rel_scene, renderer, cam, rng, start_act, end_act)
    return SeqResult(rel_scene, job.subject, job.action, scene, "", T, types, (start_act, end_act), extra={"folder": folder})


def _write_h2o_sequence(cfg, job, out, rel_scene, renderer, cam, rng, start_act, end_act):
    """Write cam4 files into a job-unique folder; the driver renames it to its sequence number."""
    T = cam.shape[0]
    tmp = out / rel_scene / f".job_{job.action}_{job.index}"
    c4 = tmp / "cam4"
    for d in ("rgb", "hand_pose", "cam_pose", "action_label"):
        (c4 / d).mkdir(parents=True, exist_ok=True)
    n = cfg.native
    (c4 / "cam_intrinsics.txt").write_text(f"{n['fx']} {n['fy']} {n['cx']} {n['cy']} {n['width']} {n['height']}\n", encoding="utf-8")
    # Annotation dropouts: now and then a hand's pose is missing for a few frames (flag 0).
    valid = np.ones((T, 2), bool)
    if rng.random() < 0.15:
        h = int(rng.integers(2))
        a = int(rng.integers(0, max(1, T - 6)))
        valid[a:a + int(rng.integers(2, 7)), h] = False
    # A hand with a joint behind the camera plane has no camera-space annotation in H2O's
    # format (its loader refuses one flagged valid): flag it 0.
    valid &= (cam[..., 2] > 0).all(axis=-1)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 3]
    action_id = job.action + 1
    for f in range(T):
        _imwrite(c4 / "rgb" / f"{f:06d}.png", renderer.render(f), params)
        (c4 / "hand_pose" / f"{f:06d}.txt").write_text(h2o.format_hand_pose(valid[f, 0], cam[f, 0], valid[f, 1], cam[f, 1]), encoding="utf-8")
        Rwc, c = renderer.sim.camera.rot_wc[f], renderer.sim.camera.centre[f]
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = Rwc, c
        (c4 / "cam_pose" / f"{f:06d}.txt").write_text(" ".join(f"{v:.6f}" for v in M.reshape(-1)) + "\n", encoding="utf-8")
        (c4 / "action_label" / f"{f:06d}.txt").write_text(f"{action_id if start_act <= f <= end_act else 0}\n", encoding="utf-8")
    return str(tmp)


def split_of(cfg: SynthConfig, subject: int) -> str:
    """Subject-disjoint splits: the last of the benchmark's subjects are test, the ones before
    them val, the rest (and every extra training subject after them) train."""
    test_from = cfg.subjects - cfg.num_test_subjects + 1
    if subject > cfg.subjects:
        return "train"
    if subject >= test_from:
        return "test"
    if subject in cfg.val_subject_ids:
        return "val"
    return "train"


def settings_of(cfg: SynthConfig) -> dict:
    """The settings that decide the tree's bytes (all but the output folder and the worker count)."""
    d = json.loads(json.dumps(asdict(cfg)))  # tuples become lists, as they come back from a file
    del d["out"], d["workers"]
    return d


def unfinished_work(cfg: SynthConfig) -> tuple[int, int] | None:
    """(sequences, frames) an unfinished generation of cfg.out has finished; None when there is none."""
    marks = _work_folder(cfg) / RESUME_DIR
    if not (marks / SETTINGS_JSON).is_file():
        return None
    done = [json.loads(p.read_text(encoding="utf-8")) for p in marks.glob("job-*.json")]
    return len(done), sum(int(d["num_frames"]) for d in done)


def _work_folder(cfg: SynthConfig) -> Path:
    out = Path(cfg.out)
    return out.with_name(out.name + ".partial")


def _job_mark(marks: Path, job: Job) -> Path:
    return marks / f"job-{job.subject}-{job.action}-{job.index}.json"


def _write_mark(marks: Path, work: Path, job: Job, result: SeqResult) -> None:
    """A finished sequence's result, written after its files and renamed into place whole."""
    d = asdict(result)
    if "folder" in d["extra"]:  # H2O: relative, so that a resume from another folder finds it
        d["extra"]["folder"] = os.path.relpath(d["extra"]["folder"], work)
    tmp = _job_mark(marks, job).with_suffix(".tmp")
    tmp.write_text(json.dumps(d), encoding="utf-8")
    os.replace(tmp, _job_mark(marks, job))


def _read_mark(path: Path, work: Path) -> SeqResult:
    d = json.loads(path.read_text(encoding="utf-8"))
    if "folder" in d["extra"]:
        d["extra"]["folder"] = str(work / d["extra"]["folder"])
    d["segment"] = tuple(d["segment"])
    return SeqResult(**d)


def _start_or_continue(cfg: SynthConfig, overwrite: bool, resume: bool) -> Path:
    """The work folder, made for a new generation or checked against cfg for a resumed one."""
    out, work = Path(cfg.out), _work_folder(cfg)
    marks = work / RESUME_DIR
    settings = settings_of(cfg)
    if resume:
        if not (marks / SETTINGS_JSON).is_file():
            raise SynthError(f"{work}: no unfinished generation to continue (--resume); run without --resume to start one")
        saved = json.loads((marks / SETTINGS_JSON).read_text(encoding="utf-8"))
        for key, value in settings.items():
            if saved.get(key) != value:
                raise SynthError(f"--resume: the unfinished generation in {work} has {key}={saved.get(key)!r}, "
                                 f"this command {value!r}; give its settings, or --overwrite to start over")
        return work
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise SynthError(f"{out}: output folder exists and is not empty (pass --overwrite to replace it)")
    if work.exists():
        if not overwrite and (marks / SETTINGS_JSON).is_file():
            raise SynthError(f"{work}: holds an unfinished generation; --resume continues it, --overwrite starts over")
        shutil.rmtree(work)
    marks.mkdir(parents=True)
    (marks / SETTINGS_JSON).write_text(json.dumps(settings, indent=2) + "\n", encoding="utf-8")
    return work


def generate(cfg: SynthConfig, overwrite: bool = False, progress=None, resume: bool = False) -> dict:
    """Write the whole tree at cfg.out; returns the summary dict. progress(done, total) is called per
    sequence. resume: continue the unfinished generation of cfg.out (the same settings) from its
    finished sequences."""
    cfg.validate()
    out = Path(cfg.out)
    work = _start_or_continue(cfg, overwrite, resume)
    marks = work / RESUME_DIR
    taxonomy = load_taxonomy()
    specs = cfg.action_specs
    jobs = [Job(s, a, i) for s in range(1, cfg.all_subjects + 1) for a in range(len(specs)) for i in range(cfg.sequences_per_action)]
    finished = {j: _read_mark(_job_mark(marks, j), work) for j in jobs if _job_mark(marks, j).is_file()}
    todo = [j for j in jobs if j not in finished]
    args = [(cfg, j, str(work)) for j in todo]

    def done(job: Job, result: SeqResult) -> None:
        _write_mark(marks, work, job, result)
        finished[job] = result
        if progress:
            progress(len(finished), len(jobs))

    if cfg.workers > 1 and len(todo) > 1:
        # Sequences are the unit of parallelism; each worker draws with one OpenCV thread.
        # Spawned, not forked: a fork of a process that already runs threads (OpenCV's pool,
        # onnxruntime, torch, a caller's server) can inherit a held lock and hang forever.
        with get_context("spawn").Pool(cfg.workers, initializer=cv2.setNumThreads, initargs=(1,)) as pool:
            for job, r in zip(todo, pool.imap(render_job, args, chunksize=1)):
                done(job, r)
    else:
        for job, a in zip(todo, args):
            done(job, render_job(a))
    results = [finished[j] for j in jobs]
    if cfg.format == "h2o":
        _finish_h2o(cfg, work, results)
    else:
        _finish_fpha(cfg, work, results)
    _write_hand_types(cfg, work, results, taxonomy.names)
    summary = _summary(cfg, results, taxonomy.names)
    (work / SUMMARY_JSON).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (work / SUMMARY_MD).write_text(summary_markdown(summary), encoding="utf-8")
    shutil.rmtree(marks)
    if out.exists():
        shutil.rmtree(out)
    os.replace(work, out)
    return summary


def _finish_fpha(cfg: SynthConfig, work: Path, results: list[SeqResult]) -> None:
    specs = cfg.action_specs
    lines = ["action_id action_name object_name object_pose scenario"]
    for i, a in enumerate(specs):
        lines.append(f"{i + 1} {a.name} {a.object} 0 {SCENARIOS.get(a.object, 'kitchen')}")
    (work / fpha.INFO_FILE).write_text("\n".join(lines) + "\n", encoding="utf-8")
    # FPHA's split file has Training and Test lists only: the validation subjects are in
    # Training, and the summary's val_subjects tells the data layer to hold them out.
    train = [r for r in results if split_of(cfg, r.subject) in ("train", "val")]
    test = [r for r in results if split_of(cfg, r.subject) == "test"]
    body = [f"Training {len(train)}"] + [f"{r.rel} {r.action}" for r in train] + [f"Test {len(test)}"] + [f"{r.rel} {r.action}" for r in test]
    (work / fpha.SPLIT_FILE).write_text("\n".join(body) + "\n", encoding="utf-8")


def _finish_h2o(cfg: SynthConfig, work: Path, results: list[SeqResult]) -> None:
    # Number the recordings per (subject, scene) in job order, then write the label files.
    counters: Counter = Counter()
    rows = {"train": [], "val": [], "test": []}
    for seg_id, r in enumerate(results, start=1):
        key = r.rel
        num = counters[key]
        counters[key] += 1
        tmp = Path(r.extra.pop("folder"))
        final = work / key / str(num)
        if tmp.is_dir() or not final.is_dir():  # else renamed by a finish that was cut short
            os.replace(tmp, final)
        r.rel = f"{key}/{num}"
        r.column = str(num)
        split = split_of(cfg, r.subject)
        a, b = r.segment
        label = [str(r.action + 1)] if split != "test" else []
        rows[split].append(" ".join([str(seg_id), r.rel, *label, str(a), str(b), "0", str(r.num_frames - 1)]))
    d = work / h2o.LABEL_DIR
    d.mkdir(parents=True, exist_ok=True)
    for split, fname in h2o.SPLIT_FILES.items():
        header = "id path start_act end_act start_frame end_frame" if split == "test" else \
            "id path action_label start_act end_act start_frame end_frame"
        (d / fname).write_text("\n".join([header] + rows[split]) + "\n", encoding="utf-8")


def _write_hand_types(cfg: SynthConfig, work: Path, results: list[SeqResult], names: list[str]) -> None:
    index = {n: i for i, n in enumerate(names)}
    cells: dict = {}
    for r in results:
        subj = f"Subject_{r.subject}" if cfg.format == "fpha" else f"subject{r.subject}"
        for hand, types in r.types.items():
            fname = "hand_type.txt" if cfg.format == "fpha" else f"hand_type_{hand}.txt"
            write_plain(work / HAND_TYPES_PLAIN / r.rel / fname, types)
            suffix = "" if cfg.format == "fpha" else hand
            cells.setdefault((subj, suffix), {})[(r.row, r.column)] = [(s, e, index[t]) for s, e, t in runs(types)]
    write_range_csvs(work / HAND_TYPES_CSV, cells, names)


def _summary(cfg: SynthConfig, results: list[SeqResult], names: list[str]) -> dict:
    specs = cfg.action_specs
    objects = object_names(specs)
    splits = ("train", "val", "test")
    clips = {a.name: {s: 0 for s in splits} for a in specs}
    frames_action = {a.name: 0 for a in specs}
    hands = ("right",) if cfg.format == "fpha" else ("left", "right")
    per_type = {n: {h: 0 for h in hands} for n in names}
    for r in results:
        clips[specs[r.action].name][split_of(cfg, r.subject)] += 1
        frames_action[specs[r.action].name] += r.num_frames
        for h in hands:
            for t in r.types[h]:
                per_type[t][h] += 1
    test_from = cfg.subjects - cfg.num_test_subjects + 1
    return {
        "generator": "fhtp-synth",
        "version": 2,
        "format": cfg.format,
        "seed": cfg.seed,
        "subjects": cfg.subjects,
        "test_subjects": list(range(test_from, cfg.subjects + 1)),
        "val_subjects": cfg.val_subject_ids,
        "extra_train_subjects": list(range(cfg.subjects + 1, cfg.all_subjects + 1)),
        "skin_tones": {str(subject): tone for subject, tone in cfg.skin_tones},  # overridden ones only
        "sequences_per_action": cfg.sequences_per_action,
        "frame_size": list(cfg.size),
        "native_size": [cfg.native["width"], cfg.native["height"]],
        "fps": FPS,
        "duration_scale": cfg.duration_scale,
        "actions": [a.name for a in specs],
        "objects": objects,
        "action_objects": [a.object for a in specs],
        "hand_types": list(names),
        "sequences": len(results),
        "frames": int(sum(r.num_frames for r in results)),
        "clips_per_action": clips,
        "frames_per_action": frames_action,
        "frames_per_hand_type": per_type,
    }


def summary_markdown(s: dict) -> str:
    splits = list(next(iter(s["clips_per_action"].values())).keys())
    hands = list(next(iter(s["frames_per_hand_type"].values())).keys())
    n_test = len(s["test_subjects"])
    val_fix = "--val-subjects 1" if s["subjects"] - n_test >= 2 else f"--subjects {n_test + 2}"
    lines = [f"# fhtp-synth: {s['format'].upper()} layout, seed {s['seed']}", "",
             f"{s['subjects']} subjects (test: {', '.join(map(str, s['test_subjects']))}; "
             f"validation: {', '.join(map(str, s['val_subjects'])) or 'none'})"
             + (f" and {len(s['extra_train_subjects'])} extra training subjects "
                f"({', '.join(map(str, s['extra_train_subjects']))})" if s.get("extra_train_subjects") else "")
             + f", {s['sequences_per_action']} sequences per action and subject, {s['sequences']} sequences, "
             f"{s['frames']} frames at {s['frame_size'][0]}x{s['frame_size'][1]}, {s['fps']:g} fps.", "",
             *([f"FPHA's layout has no validation list: the split file's Training list holds the validation subjects "
                f"too; `--data synth` reads val_subjects from synth_summary.json and holds them out as val (trainval "
                f"keeps them), `--data fpha` applies the real dataset's rule (every {fpha.VAL_EVERY}th Training "
                "sequence of each action, sharing subjects with train).", ""] if s["format"] == "fpha" else []),
             *([f"No validation subject: fhtp-train trains without validation (best.safetensors is the last epoch); "
                f"{val_fix} gives one.", ""] if not s["val_subjects"] else []),
             "| action | object | " + " | ".join(f"{x} clips" for x in splits) + " | frames |",
             "|---|---|" + "---:|" * (len(splits) + 1)]
    for a, o in zip(s["actions"], s["action_objects"]):
        c = s["clips_per_action"][a]
        lines.append(f"| {a} | {o} | " + " | ".join(str(c[x]) for x in splits) + f" | {s['frames_per_action'][a]} |")
    lines += ["", "| hand type | " + " | ".join(f"frames ({h})" for h in hands) + " |", "|---|" + "---:|" * len(hands)]
    for t, c in s["frames_per_hand_type"].items():
        if any(c.values()):
            lines.append(f"| {t} | " + " | ".join(str(c[h]) for h in hands) + " |")
    unused = [t for t, c in s["frames_per_hand_type"].items() if not any(c.values())]
    if unused:
        lines += ["", f"Types with no frames: {', '.join(unused)}."]
    return "\n".join(lines) + "\n"
