"""The accuracy study's finished runs on disk, so a killed study continues where it stopped.

Owns: ``RunStore`` (one file per finished task, ``FOLDER/NAME.pkl``: its sha256, then a pickle of
the store's key, the task's key and its result; written atomically, read back only when the
digest, the store's key and the task's key all match; ``clean``: the temporaries of a kill).

The store's key is the fingerprint (``taichidem.record.identity.fingerprint``) of the study's
configuration, its knobs and this code's version: a record of other settings or of another
engine is not used (it is overwritten when its task runs again). The seeds are not in the key:
a study run again with more seeds reuses the runs of the seeds it had, which is how the study
adds seeds until every setting is decided (``study.run_study``'s ``max_seeds``).
"""
from __future__ import annotations

import hashlib
import pickle
from dataclasses import asdict
from pathlib import Path

from taichidem.record.files import TEMP_SUFFIX, write_bytes
from taichidem.record.identity import fingerprint


class RunStore:
    """Finished runs of one study configuration in ``folder`` (made on first write)."""

    def __init__(self, folder, config, knobs):
        self.folder = Path(folder)
        self.key = fingerprint(dict(config=asdict(config), knobs=list(knobs)))

    @staticmethod
    def clean(folder) -> list[Path]:
        """Delete the temporary files that a killed study left in ``folder`` (a record being
        written: ``taichidem.record.files``' ``.NAME.*.tmp``); returns them."""
        gone = [p for p in Path(folder).glob(f".*{TEMP_SUFFIX}") if p.is_file()]
        for p in gone:
            p.unlink(missing_ok=True)
        return gone

    def path(self, task) -> Path:
        return self.folder / f"{task.name}.pkl"

    def load(self, task) -> tuple[dict | None, str | None]:
        """(the saved result of ``task``, None), or (None, why): why None where there is no
        record, else a phrase naming the file and what failed (damaged, other settings)."""
        path = self.path(task)
        try:
            data = path.read_bytes()
        except OSError:
            return None, None
        digest, _, body = data.partition(b"\n")
        if hashlib.sha256(body).hexdigest().encode() != digest:
            return None, f"{path} does not match its digest (damaged or cut short)"
        try:
            doc = pickle.loads(body)
        except Exception as exc:  # a pickle of classes that changed fails in many ways
            return None, f"{path} does not unpickle ({type(exc).__name__})"
        if not isinstance(doc, dict) or doc.get("store") != self.key:
            return None, None   # other settings or code: not this study's run
        if doc.get("task") != list(task.key):
            return None, f"{path} holds another task"
        return doc["result"], None

    def save(self, task, result: dict) -> Path:
        """Write ``task``'s result atomically (``taichidem.record.files.write_bytes``)."""
        body = pickle.dumps(dict(store=self.key, task=list(task.key), result=result),
                            protocol=pickle.HIGHEST_PROTOCOL)
        self.folder.mkdir(parents=True, exist_ok=True)
        return write_bytes(self.path(task), hashlib.sha256(body).hexdigest().encode() + b"\n" + body)
