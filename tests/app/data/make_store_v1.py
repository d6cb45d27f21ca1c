"""How store_v1.sqlite and store_v1_samples.npz were made: run with the code of the release before sample
format 2 (commit aee8543) first on the path, e.g.

    git archive aee8543 | tar -x -C /tmp/old && cd /tmp/old && PYTHONPATH=/tmp/old python make_store_v1.py DIR

A store at schema revision 0001 with one interrupted session (no summary): 1500 samples of a real simulated
hip ROM run in six format-1 (zlib) chunks, with NaN, +inf and -inf planted at samples 700-702.
"""

import sqlite3
import sys
from pathlib import Path

import numpy as np

from app.live import states
from app.store import crud
from app.store.db import make_engine, make_sessionmaker, migrate
from app.store.models import Session
from bench.service_load import _limits, recorded_run

out = Path(sys.argv[1])
t, arrays, (spec, ex) = recorded_run(1500)
arrays = {k: np.array(v) for k, v in arrays.items()}
arrays["q"][700, 1] = np.nan
arrays["tau"][701, 2] = np.inf
arrays["error"][702, 0] = -np.inf
db_path = out / "store_v1.sqlite"
db_path.unlink(missing_ok=True)
engine = make_engine(f"sqlite:///{db_path}")
migrate(engine)
with make_sessionmaker(engine)() as db:
    admin = crud.create_user(db, "admin", "old-store-password", is_admin=True)
    p = crud.create_patient(
        db,
        {"code": "OLD-001", "leg_side": "left", "body_mass_kg": 75.0, "height_m": 1.75, "notes": "", **_limits()},
        admin,
    )
    rx = crud.create_prescription(
        db,
        p,
        spec.model_dump(mode="json") | {"patient_id": p.id},
        {k: v for k, v in ex.derived.items() if k != "stability"},
        admin,
    )
    s = Session(
        patient_id=p.id, prescription_id=rx.id, state=states.INTERRUPTED, created_by=admin.id, sim_t=float(t[-1])
    )
    db.add(s)
    db.flush()
    crud.add_event(db, s.id, "state", "session scheduled", t=0.0, data={"state": states.SCHEDULED}, commit=False)
    crud.add_event(db, s.id, "state", "session started", t=0.0, data={"state": states.RUNNING}, commit=False)
    for seq, a in enumerate(range(0, t.size, 250)):
        crud.add_chunk(db, s.id, seq, a, t[a : a + 250], {k: v[a : a + 250] for k, v in arrays.items()})
    db.commit()
engine.dispose()
c = sqlite3.connect(db_path)
c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
c.execute("VACUUM")
c.close()
np.savez_compressed(out / "store_v1_samples.npz", t=t, **{k: v.astype(np.float32) for k, v in arrays.items()})
