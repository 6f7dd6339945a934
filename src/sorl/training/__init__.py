"""Training: the loop (:mod:`.loop`), one episode and one evaluation (:mod:`.episodes`), the
files of a run directory (:mod:`.records`, :mod:`.traces`) and what a person watching a run
sees (:mod:`.monitor`).

Nothing is imported here, so that :mod:`.records` (the run directory's file names) stays cheap to
import for code that only reads runs.
"""
