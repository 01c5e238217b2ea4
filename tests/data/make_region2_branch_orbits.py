"""Write ``region2_branch_orbits.npz``: five orbits of the region II branch (blade 3 lost,
c_b = 0.02) that ``tests/test_region2.py`` re-converges to pin down how the branch ends.

The whole continuation from the Hopf point to the first speed fold takes about half an
hour on two cores, too long for ``make test``; the test re-converges the stored nodes at
their speeds (so every number it checks is computed again) instead of continuing.

    .venv/bin/python tests/data/make_region2_branch_orbits.py
"""

from pathlib import Path

import numpy as np

from autobal.runtime import dynamics as dyn
from autobal.runtime import region2 as r2
from autobal.runtime.paper import paper_config


def main() -> None:
    one = paper_config().replace(blades__missing=[3])
    h = r2.hopf(one, 9000.0, 9500.0)
    br = r2.continue_from_hopf(one, h, 4900.0, progress=lambda s: print(f"{s.rpm:9.3f} rpm  T {s.period * 1e3:7.3f} ms",
                                                                        flush=True))
    print(br.end)
    pts = br.points
    fold = next(i for i, f in enumerate(pts) if br.speed_folds and f.rpm == br.speed_folds[0]["rpm"])
    picks = [int(np.argmin([abs(p.rpm - 5320.0) + 1e6 * (i > fold) for i, p in enumerate(pts)])),
             int(np.argmin([abs(p.rpm - 5120.0) + 1e6 * (i > fold) for i, p in enumerate(pts)])),
             fold - 2, fold, min(fold + 6, len(pts) - 1)]
    r2.save_orbits(Path(__file__).with_name("region2_branch_orbits.npz"),
                   [dyn.OrbitPoint(pts[i].orbit, pts[i].rpm) for i in picks])
    print("stored", [round(pts[i].rpm, 3) for i in picks])


if __name__ == "__main__":
    main()
