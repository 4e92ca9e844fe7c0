"""The data layer: what the network trains and is checked on, before any training code.

fpha.py and h2o.py (the real datasets' layouts), sequences.py (one sequence's record and the
conventions every reader follows), hand_type_labels.py (per-frame hand-type label files),
clips.py (which frames a clip takes), augment.py, cache.py (decoded frames kept between
epochs), dataset.py (the clip-batch contract: open_dataset, collate_clips), data_bench.py
(its throughput), synth/ (the generator and fhtp-synth).

Nothing is imported here: the readers and the generator need no torch, only dataset.py does.
"""
