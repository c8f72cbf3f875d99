#!/usr/bin/env python3
"""The two studies of docs/estimation.md ("How fast a loss can be rejected") on the four-tank
example, printed as Markdown tables.

  scripts/estimation_study.py decay [--four-tank PATH]
      fits the decay rate per sample of |h - r| after the 10 % loss of a pump at 2000 s
      (noise-free, levels only), over 2400-2900 s, for several tunings and both pumps, next to
      the rate of the model's right-half-plane zero that four_tank reports.
  scripts/estimation_study.py seeds [--seeds N] [--four-tank PATH]
      runs N noise seeds with and without the loss of q_a, for several disturbance random-walk
      levels (--kalman-wd), and prints the median and the largest phase-end |mean error| over
      the seeds.

Every run is the certified tuning of docs/estimation.md plus the options in the tables.
"""
import argparse
import csv
import json
import math
import os
import statistics
import subprocess
import tempfile

CERTIFIED = {"--pairing": "qb-to-1", "--np": "120", "--r": "1", "--terminal-cost": "riccati",
             "--measure": "levels"}
SCHEMES = ["cmpc", "dmpc", "cpdmpc"]


def run(four_tank, options, out):
    """Runs four_tank with the certified tuning, `options` (name, value pairs) overriding it."""
    settings = dict(CERTIFIED)
    settings.update(zip(options[::2], options[1::2]))
    command = [four_tank] + [word for pair in settings.items() for word in pair]
    subprocess.run(command + ["--out", out], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with open(os.path.join(out, "summary.json")) as f:
        return json.load(f)


def decay_rate(path, t0, t1, ts=5.0):
    """Least-squares slope of log |h - r| against the sample index over [t0, t1]."""
    xs, ys = [], []
    with open(path) as f:
        for row in csv.DictReader(f):
            t = float(row["t_s"])
            if t0 <= t <= t1:
                e = math.hypot(float(row["h1_m"]) - float(row["r1_m"]),
                               float(row["h2_m"]) - float(row["r2_m"]))
                xs.append(t / ts)
                ys.append(math.log(e))
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
    return math.exp(slope)


def decay(four_tank, tmp):
    tunings = [("certified", []), ("R = 0.1", ["--r", "0.1"]), ("Nu = 8", ["--nu", "8"]),
               ("beta = 0.9", ["--beta", "0.9"]), ("kalman-wd 1e-2", ["--kalman-wd", "1e-2"])]
    print("| tuning | loss | " + " | ".join(SCHEMES) + " | model's zero, exp(-s0 Ts) |")
    print("|---|---|" + "---:|" * (len(SCHEMES) + 1))
    for name, options in tunings:
        for pump in ["qa", "qb"]:
            s = run(four_tank, options + ["--pump-loss", pump + ":0.1@2000"], tmp)
            rates = [decay_rate(os.path.join(tmp, c + ".csv"), 2400, 2900) for c in SCHEMES]
            zero = s["scenario"]["nonminimum_phase_zero"]["mirrored_rate_per_sample"]
            print("| %s | %s | %s | %.4f |" % (name, pump, " | ".join("%.4f" % r for r in rates),
                                               zero))


def seeds(four_tank, tmp, count):
    print("| --kalman-wd | scheme | no loss: 1000 / 3000 / 6000 s, median (max) [mm] "
          "| loss of q_a at 2000 s: 1000 / 3000 / 6000 s, median (max) [mm] |")
    print("|---|---|---|---|")
    for wd in ["1e-4", "3e-4", "1e-3"]:
        errors = {}
        for loss in [False, True]:
            for seed in range(1, count + 1):
                options = ["--noise-std", "0.001", "--noise-seed", str(seed), "--kalman-wd", wd]
                if loss:
                    options += ["--pump-loss", "qa:0.1@2000"]
                s = run(four_tank, options, tmp)
                for name, c in s["controllers"].items():
                    for p in c["phase_end_mean_errors"]:
                        e = 1e3 * max(abs(p["mean_e1_m"]), abs(p["mean_e2_m"]))
                        errors.setdefault((name, loss, p["t_s"]), []).append(e)
        for name in SCHEMES:
            cells = []
            for loss in [False, True]:
                cells.append(" / ".join(
                    "%.2f (%.2f)" % (statistics.median(errors[(name, loss, t)]),
                                     max(errors[(name, loss, t)]))
                    for t in [1000.0, 3000.0, 6000.0]))
            print("| %s | %s | %s |" % (wd, name, " | ".join(cells)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", choices=["decay", "seeds"])
    parser.add_argument("--seeds", type=int, default=20, help="noise seeds per setting")
    parser.add_argument("--four-tank", default="build/release/examples/four_tank")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        if args.study == "decay":
            decay(args.four_tank, tmp)
        else:
            seeds(args.four_tank, tmp, args.seeds)


if __name__ == "__main__":
    main()
