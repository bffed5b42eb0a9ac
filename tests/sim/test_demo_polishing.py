"""The demo's §4 experiment polishes as it did before the trial drivers became one.

The references were recorded from ``run_demo(seed=3, grid_mm=1.0, trials=3)`` (the small
camera of ``test_demo.py``) before the change: the flat's poses of each alignment and what
the demo's trial step made of them. The poses are inputs here, so a change of the virtual
machine does not move these numbers; a change of the polishing does.
"""

from __future__ import annotations

import numpy as np

from mrfpos.geometry import load_workpiece
from mrfpos.polishing import resolve_process, simulate_trials
from mrfpos.sim.demo import part_plan

RTOL = 1e-9
SEED = 3

#: Per alignment: the pose of each trial and the recorded (RMS, PV) after and ideal, nm.
RECORDED = {
    "traditional": {
        "poses": [
            [
                -0.026673963959991283,
                -0.011687241624376959,
                0.00557738165109214,
                0.009932480475864477,
                -0.01578328108392819,
                -0.04438076362249025,
            ],
            [
                0.010152961088115454,
                -0.0026725149808508597,
                -0.002453243403369306,
                -0.00707891585751772,
                0.005291371612751707,
                -0.07996584289232239,
            ],
            [
                0.004777051884620723,
                -0.0016539103956107297,
                -0.008225797363206937,
                0.008894395445098222,
                0.0025878824241409807,
                -0.011125556206905432,
            ],
        ],
        "rms_after": [6.920818943899257, 5.007084476695146, 3.6637232146894414],
        "pv_after": [41.55601834989383, 29.904101397614767, 25.421562199138968],
        "rms_ideal": [4.699487424400972, 5.058646087918277, 3.7157741155237733],
        "pv_ideal": [31.73316950452607, 29.323409967734648, 24.011397881009653],
    },
    "self_positioning": {
        "poses": [
            [
                -0.0005189186048567308,
                0.0004890303793229668,
                -4.66581649631332e-06,
                0.0011908351107400945,
                -0.00107690058219919,
                -0.00043273598134489967,
            ],
            [
                -0.0005189186048567308,
                0.0004890303793229668,
                -4.66581649631332e-06,
                0.0011908351107400945,
                -0.00107690058219919,
                -0.00043273598134489967,
            ],
            [
                -0.0005189186048567308,
                0.0004890303793229668,
                -4.66581649631332e-06,
                0.0011908351107400945,
                -0.00107690058219919,
                -0.00043273598134489967,
            ],
        ],
        "rms_after": [4.856654859691047, 5.089105745783118, 3.669356710731397],
        "pv_after": [32.649513401959794, 29.18331002832197, 23.59733827944761],
        "rms_ideal": [4.699487424400972, 5.058646087918277, 3.7157741155237733],
        "pv_ideal": [31.73316950452607, 29.323409967734648, 24.011397881009653],
    },
}
AT_2SIGMA_POSE = [
    0.0007425742920601644,
    0.0007726484032872302,
    0.0016333198162101893,
    0.003601905887719665,
    0.003601915352026877,
    0.0013579728875167717,
]
AT_2SIGMA_ETA = 0.9748170395999778


def test_the_demo_trials_give_the_recorded_numbers():
    wp = load_workpiece("flat")
    model = resolve_process("default", seed=SEED)
    plan = part_plan(wp, model, grid_mm=1.0, seed=SEED * 1000)  # the demo's first part
    poses = {k: np.array(v["poses"]) for k, v in RECORDED.items()}
    poses["at_2sigma"] = np.array(AT_2SIGMA_POSE)
    ts = simulate_trials(plan, poses, process=model, trials=3, executor="serial")
    for key, ref in RECORDED.items():
        t = ts[key]
        for attr, name in (
            ("rms_after_nm", "rms_after"),
            ("pv_after_nm", "pv_after"),
            ("rms_ideal_nm", "rms_ideal"),
            ("pv_ideal_nm", "pv_ideal"),
        ):
            np.testing.assert_allclose(getattr(t, attr), ref[name], rtol=RTOL, atol=0)
    np.testing.assert_allclose(np.mean(ts["at_2sigma"].eta), AT_2SIGMA_ETA, rtol=RTOL)
