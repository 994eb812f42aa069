"""Writing results: every file is written under a temporary name and renamed into place,
so a folder never holds a half-written result, and a run's files are committed as a set.

- claim: a run claims its output folder (made if missing, locked with flock), so that one
  run at a time writes into it, and a run refused before writing leaves nothing behind;
- staging: a run's files are staged in a folder inside the output folder and committed as
  one set through a journal, which the next run completes if the first was killed;
- files: one file written atomically (temporary name, fsync, rename), SHA-256, JSON;
- results: the result files (HDF5 and XDMF, STL, taoreg.log), what a run records of itself
  with them (Provenance), and the room they need.

Containment: nothing outside the output folder is read, written, moved or deleted because
of what is inside it.  The entries taoreg looks for in the folder (the lock, the journal,
the staging folders) are examined with lstat and opened with O_NOFOLLOW; anything that is
not what taoreg leaves there is refused in one line naming it, and left as it is (never
followed, never deleted: the user removes it).  Rank 0 writes; nothing here is collective.
"""
from .claim import LOCK, Claim, claim, make_folder
from .files import fsync, put_in_place, sha256, temporary_for, write_atomically, write_json
from .results import (ABOUT, CONSOLE, LOG, STL_HEADER, UNITS, Provenance, check_room, hdf5_bytes,
                      library_provenance, megabytes, write_log, write_result, write_stl, write_texts)
from .staging import JOURNAL, LAST, Staging, check_journal, roll_forward

__all__ = ["LOCK", "Claim", "claim", "make_folder",
           "fsync", "put_in_place", "sha256", "temporary_for", "write_atomically", "write_json",
           "ABOUT", "CONSOLE", "LOG", "STL_HEADER", "UNITS", "check_room", "hdf5_bytes", "megabytes", "write_log",
           "write_result", "write_stl", "write_texts", "Provenance", "library_provenance",
           "JOURNAL", "LAST", "Staging", "check_journal", "roll_forward"]
