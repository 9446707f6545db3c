"""Machine identification speed (make bench): point counts against ICP (host/vision/scan_identification.py)
on the same emulated scans in one run, as a ratio of CPU time per scan, with each method's accuracy (the
ratio counts at equal accuracy only); and the global registration (FPFH + RANSAC + ICP) against ICP on
the first --global-scans of them (it is slower: a ratio, no bar). The scans come from the emulator's
command (python -m floorloop.sim_bridge.sensors.scan_dataset), as a recording and its ground truth."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from floorloop.cells.laser_specs import MachineModel
from floorloop.host.vision.scan_identification import GlobalRegistration, Icp, PointCounts, scan_points_world
from floorloop.protocol.laser_scans import read_recording


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scans", type=int, default=300)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--global-scans", type=int, default=30)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as out:
        subprocess.run([sys.executable, "-m", "floorloop.sim_bridge.sensors.scan_dataset", "--seed", str(args.seed),
                        "--count", str(args.scans), "--out", out], check=True, stdout=subprocess.DEVNULL)
        truth = json.loads((Path(out) / "truth.json").read_text())
        scans = list(read_recording(Path(out) / "scans.fllr"))
    models = {m["name"]: MachineModel(**m) for m in truth["models"]}
    per = truth["scanners_per_sample"]
    inputs = []
    for k, layout in enumerate(truth["samples"]):
        points, eye = scan_points_world(scans[k * per:(k + 1) * per])
        target = next(m for m in layout["machines"] if m["name"] == layout["target"])
        inputs.append((points, tuple(target["expected"]), [models[m["model"]] for m in layout["machines"]], tuple(eye),
                       layout["target_model"]))
    def run(method, samples):
        answers = [method.identify(p, place, candidates, eye) for p, place, candidates, eye, _ in samples]
        return (sum(a.model == truth for a, (*_, truth) in zip(answers, samples)) / len(samples),
                sum(a.seconds for a in answers) / len(samples))

    results = {method.name: run(method, inputs) for method in (PointCounts(), Icp())}
    print(f"machine identification, {args.scans} emulated scans (seed {args.seed}), CPU time per scan:")
    for name, (accuracy, seconds) in results.items():
        print(f"  {name:<15} {seconds * 1e3:8.3f} ms   accuracy {accuracy:.1%}")
    (count_acc, count_s), (icp_acc, icp_s) = results["point counts"], results["ICP"]
    print(f"  point counts / ICP: {icp_s / count_s:.1f}x faster "
          f"({'at equal or better accuracy' if count_acc >= icp_acc else 'BUT LESS ACCURATE'}; bar: >= 10x)")
    subset = inputs[:args.global_scans]
    (fpfh_acc, fpfh_s), (icp_sub_acc, icp_sub_s) = run(GlobalRegistration(), subset), run(Icp(), subset)
    print(f"  on the first {len(subset)}: {GlobalRegistration.name} {fpfh_s * 1e3:8.3f} ms accuracy {fpfh_acc:.1%}, "
          f"ICP {icp_sub_s * 1e3:.3f} ms accuracy {icp_sub_acc:.1%}: the global registration {fpfh_s / icp_sub_s:.1f}x "
          f"ICP's time")
    return 0 if icp_s / count_s >= 10 and count_acc >= icp_acc else 1


if __name__ == "__main__":
    raise SystemExit(main())
