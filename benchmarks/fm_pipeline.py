"""Forward-model pipeline speed and accuracy on a twin (thesis §6.1-6.2), one thread.

Prints: time to collect N dynamic samples, time to fit fm-lstm (T=3) and fm-ann on
them, their held-out test errors, the error on a fresh dataset with another seed, and
the LSTM simulator's steps per second at batch 1 and 1024.

    python benchmarks/fm_pipeline.py [--robot i-support] [--samples 10000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from harness import datasets, plugins
from harness_plugins.models.nets import FMANN, FMLSTM
from harness_plugins.robots.lstm_sim import LSTMSimulator


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robot", default="i-support")
    ap.add_argument("--samples", type=int, default=10000)
    ap.add_argument("--horizon", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rec = plugins.get_robot(args.robot)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        datasets.collect(plugins.instantiate(rec), "dynamic", args.samples, d / "d.mcap", seed=0, progress=False)
        t_collect = time.perf_counter() - t0
        datasets.collect(plugins.instantiate(rec), "dynamic", 2000, d / "fresh.mcap", seed=1, progress=False)
        ds, fresh = datasets.load(d / "d.mcap"), datasets.load(d / "fresh.mcap")
        print(f"collect {args.samples} dynamic samples on {args.robot}: {t_collect:.1f} s")
        for cls in (FMANN, FMLSTM):
            t0 = time.perf_counter()
            m = cls(horizon=args.horizon).fit(ds, progress=False)
            t_fit = time.perf_counter() - t0
            test, fr = m.meta["test"], m.evaluate(fresh)
            line = f"{cls.kind} T={args.horizon}: fit {t_fit:.1f} s ({m.meta['epochs_run']} epochs); test tip "
            line += f"{test['tip_mean_mm']:.2f} ± {test['tip_std_mm']:.2f} mm"
            if "mid_mean_mm" in test:
                line += f", mid {test['mid_mean_mm']:.2f} ± {test['mid_std_mm']:.2f} mm"
            line += f"; fresh data (seed 1) tip {fr['tip_mean_mm']:.2f} mm"
            print(line)
            m.save(d / cls.kind)
        sim = LSTMSimulator(str(d / "fm-lstm"))
        for b in (1, 1024):
            sim.reset(0, batch_size=b)
            a = torch.rand(b, sim.spec.n_actuators, dtype=torch.float64) * 100
            n = 2000 if b == 1 else 300
            for _ in range(20):
                sim.step(a)
            t0 = time.perf_counter()
            for _ in range(n):
                sim.step(a)
            print(f"lstm-sim batch {b}: {n * b / (time.perf_counter() - t0):,.0f} steps/s")


if __name__ == "__main__":
    main()
