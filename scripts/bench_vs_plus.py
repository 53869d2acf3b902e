#!/usr/bin/env python3
"""marus against PLUS's volume reconstructor (vrbench), run alternately on the same cases and cores.

    bench_vs_plus.py VRBENCH MARUS [--runs 5] [--threads 2] [--spacings 0.5 0.2] [--plus-data DIR]
                     [--backend cpu|gpu]

For each PLUS regression case of data/plus (NN MEAN + STICK, LINEAR MAXIMUM, TRUS NN LATEST with fan)
at each spacing, the config is copied with OutputSpacing replaced, then vrbench (IGSIO's
vtkIGSIOVolumeReconstructor, NumberOfThreads = --threads) and `marus compound --backend cpu` (or
--backend gpu: the GPU path on whatever adapter wgpu finds; RAYON_NUM_THREADS = --threads) run one after the other, --runs times. Each run's times are read from
the programs' own lines (vrbench: insert_s, fill_s, total_s; marus: `timing: ... insert_s= fill_s=
total_s=`) and the whole process is timed here. The table gives medians and the ratios PLUS / marus
(above 1: marus is faster), measured in this one run: the machine's speed varies from day to day, so
only ratios taken side by side mean anything. The volumes are compared voxel by voxel (identical and
within +-2 grey levels) with PLUS's single-threaded result (one more vrbench run with 1 thread: PLUS's
multi-threaded paste splits each frame between threads, and its MEAN then depends on their timing).
"""

import argparse
import os
import pathlib
import re
import statistics
import subprocess
import sys
import tempfile
import time
import zlib

CASES = [
    ("NN MEAN + STICK", "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"),
    ("LINEAR MAXIMUM", "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_LN_MAXI.xml"),
    ("TRUS NN LATEST, fan", "PlusDeviceSet_VolumeReconstructionOnly_SonixRP_TRUS_D70mm_NN_LATE.xml"),
]


def timed(command, env=None):
    started = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - started
    if result.returncode != 0:
        sys.exit(f"{' '.join(map(str, command))} failed:\n{result.stdout}\n{result.stderr}")
    return wall, result.stdout


def fields(line):
    return {k: float(v) for k, v in re.findall(r"(\w+)=([0-9.eE+-]+)", line)}


def read_mha(path):
    """Voxels of a MetaImage volume (raw or zlib, u8), without a third-party reader."""
    data = pathlib.Path(path).read_bytes()
    end = data.index(b"ElementDataFile = LOCAL\n") + len(b"ElementDataFile = LOCAL\n")
    header = {
        key.strip(): " ".join(value.split())
        for key, value in (line.split("=", 1) for line in data[:end].decode().splitlines() if "=" in line)
    }
    body = data[end:]
    if header.get("CompressedData", "False").lower() == "true":
        body = zlib.decompress(body)
    if header.get("ElementType") != "MET_UCHAR":
        sys.exit(f"{path}: ElementType {header.get('ElementType')} (expected MET_UCHAR)")
    return header["DimSize"], body


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("vrbench")
    ap.add_argument("marus")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--spacings", type=float, nargs="+", default=[0.5, 0.2])
    ap.add_argument("--backend", choices=["cpu", "gpu"], default="cpu")
    ap.add_argument("--plus-data", default=str(pathlib.Path(__file__).resolve().parents[1] / "data" / "plus"))
    args = ap.parse_args()
    plus = pathlib.Path(args.plus_data)
    sequence = plus / "SpinePhantomFreehand.igs.mha"
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    load = os.getloadavg()
    print(f"# marus --backend {args.backend}; {args.runs} alternating runs per case, {args.threads} thread(s) each; "
          f"load average before: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; {os.cpu_count()} cores")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for name, config_name in CASES:
            text = (plus / "config" / config_name).read_text()
            for spacing in args.spacings:
                config = tmp / f"{spacing}_{config_name}"
                config.write_text(
                    re.sub(r'OutputSpacing="[^"]*"', f'OutputSpacing="{spacing} {spacing} {spacing}"', text)
                )
                plus_out, marus_out = tmp / "plus.mha", tmp / "marus.mha"
                p_runs, m_runs = [], []
                for _ in range(args.runs):
                    wall, out = timed([args.vrbench, config, sequence, plus_out, "1", str(args.threads)])
                    line = next(l for l in out.splitlines() if l.startswith("insert_s="))
                    p_runs.append(dict(fields(line), wall_s=wall))
                    wall, out = timed(
                        [args.marus, "compound", "--input", sequence, "--config", config,
                         "--output", marus_out, "--backend", args.backend],
                        env,
                    )
                    line = next(l for l in out.splitlines() if l.startswith("timing:"))
                    m_runs.append(dict(fields(line), wall_s=wall))
                subprocess.run([args.vrbench, config, sequence, plus_out, "1", "1"], check=True,
                               capture_output=True)
                dims_p, voxels_p = read_mha(plus_out)
                dims_m, voxels_m = read_mha(marus_out)
                if dims_p != dims_m:
                    sys.exit(f"{name} {spacing} mm: dims {dims_m} (marus) vs {dims_p} (PLUS)")
                same = sum(a == b for a, b in zip(voxels_p, voxels_m))
                within = sum(abs(a - b) <= 2 for a, b in zip(voxels_p, voxels_m))
                med = lambda runs, key: statistics.median(r[key] for r in runs)
                rows.append((
                    name, spacing, dims_p,
                    med(p_runs, "insert_s"), med(m_runs, "insert_s"),
                    med(p_runs, "fill_s"), med(m_runs, "fill_s"),
                    med(p_runs, "total_s"), med(m_runs, "insert_s") + med(m_runs, "fill_s"),
                    med(p_runs, "wall_s"), med(m_runs, "wall_s"),
                    same / len(voxels_p), within / len(voxels_p),
                ))
                print(f"# {name} {spacing} mm done", flush=True)
    print()
    print("| case | spacing | dims | insert PLUS / marus | fill PLUS / marus | in-process PLUS / marus "
          "| whole process PLUS / marus | identical to PLUS (1 thread) | within +-2 |")
    print("|---|---|---|---|---|---|---|---|---|")
    ratio = lambda a, b: f"{a:.3f} / {b:.3f} s = **{a / b:.2f}x**" if b > 0 else f"{a:.3f} / {b:.3f} s"
    for r in rows:
        (name, spacing, dims, pi, mi, pf, mf, pt, mt, pw, mw, same, within) = r
        fill = ratio(pf, mf) if pf > 0.0005 else f"{pf:.3f} / {mf:.3f} s (no hole filling)"
        print(f"| {name} | {spacing} mm | {dims.replace(' ', 'x')} | {ratio(pi, mi)} | {fill} | {ratio(pt, mt)} "
              f"| {ratio(pw, mw)} | {100 * same:.2f} % | {100 * within:.2f} % |")
    load = os.getloadavg()
    print(f"\n# load average after: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
