"""What libsumo's per-vehicle calls cost from Python and from C++ (the path a compiled per-CAV step
would take; docs/measurements.md "Network runs").

    python benchmarks/libsumo_from_cpp.py [--duration 600] [--every 20]

The network benchmark's demand (`cavsumo bench network`: grid6, every junction, 300 veh/h per
origin) is built once through cavsumo, then simulated by bare SUMO through libsumo. Every
`--every` steps after the first 100 s, every vehicle is read both ways: speed, odometer and fuel
(the tracker's three getters) and the leader within 200 m (the safety monitor's `getLeader`),
through libsumo's Python module and through a small C++ library that calls libsumo's own C++ API
(`libsumo::Vehicle::getSpeed` and so on, linked against the wheel's `_libsumo.so`; it needs g++).
Prints the machine, the mean cost per vehicle of each way, and how many values differed (0: the
two ways read the same SUMO). Nothing of cavsumo uses the C++ library.
"""

from __future__ import annotations

import argparse
import ctypes
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

SOURCE = r"""
#include <string>
#include <utility>
#include <vector>
namespace libsumo {  // the signatures of libsumo's C++ API (libsumo/Vehicle.h), linked by name
struct Vehicle {
    static double getSpeed(const std::string& vehID);
    static double getDistance(const std::string& vehID);
    static double getFuelConsumption(const std::string& vehID);
    static std::pair<std::string, double> getLeader(const std::string& vehID, double dist);
};
}
static std::vector<std::string> ids;
extern "C" {
void set_ids(const char** names, int n) { ids.assign(names, names + n); }
void read_state(double* out) {
    for (size_t i = 0; i < ids.size(); ++i) {
        out[3 * i] = libsumo::Vehicle::getSpeed(ids[i]);
        out[3 * i + 1] = libsumo::Vehicle::getDistance(ids[i]);
        out[3 * i + 2] = libsumo::Vehicle::getFuelConsumption(ids[i]);
    }
}
void read_leaders(double dist, double* gaps) {
    for (size_t i = 0; i < ids.size(); ++i) {
        std::pair<std::string, double> found = libsumo::Vehicle::getLeader(ids[i], dist);
        gaps[i] = found.first.empty() ? -1.0 : found.second;
    }
}
}
"""


def build(tmp: Path) -> ctypes.CDLL:
    """Compile the C++ library against the installed libsumo and load it."""
    import libsumo

    if shutil.which("g++") is None:
        raise SystemExit("this benchmark needs g++ (the C++ side is compiled here)")
    lib_dir = Path(libsumo.__file__).parent
    src, out = tmp / "reads.cpp", tmp / "libreads.so"
    src.write_text(SOURCE, encoding="utf-8")
    link = [str(lib_dir / "_libsumo.so"), f"-Wl,-rpath,{lib_dir}"]
    subprocess.run(["g++", "-O2", "-shared", "-fPIC", str(src), "-o", str(out), *link], check=True)
    lib = ctypes.CDLL(str(out))
    lib.set_ids.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.c_int]
    lib.read_state.argtypes = [ctypes.POINTER(ctypes.c_double)]
    lib.read_leaders.argtypes = [ctypes.c_double, ctypes.POINTER(ctypes.c_double)]
    return lib


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0, help="simulated time (s)")
    ap.add_argument("--every", type=int, default=20, help="read every vehicle every this many steps")
    args = ap.parse_args()
    from cavsumo.bench import machine_info, network_demand
    from cavsumo.sim import sumo

    print(machine_info())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        lib = build(tmp)
        net, routes, step_s = network_demand(tmp, args.duration)
        (tmp / "bare").mkdir()
        sumo.start(net=net, routes=routes, out_dir=tmp / "bare", step_s=step_s, seed=1, duration_s=args.duration)
        warmup = int(round(100.0 / step_s))
        V = sumo.vehicle
        cost = {"getters, python": 0.0, "getters, c++": 0.0, "getLeader, python": 0.0, "getLeader, c++": 0.0}
        seen = differ = 0
        try:
            for k in range(int(round(args.duration / step_s))):
                sumo.step()
                if k % args.every or k < warmup:
                    continue
                ids = V.getIDList()
                if not ids:
                    continue
                names = (ctypes.c_char_p * len(ids))(*[v.encode() for v in ids])
                lib.set_ids(names, len(ids))
                state, gaps = np.empty(3 * len(ids)), np.empty(len(ids))
                t0 = time.perf_counter()
                py_state = [(V.getSpeed(v), V.getDistance(v), V.getFuelConsumption(v)) for v in ids]
                t1 = time.perf_counter()
                lib.read_state(state.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
                t2 = time.perf_counter()
                py_lead = [V.getLeader(v, 200.0) for v in ids]
                t3 = time.perf_counter()
                lib.read_leaders(200.0, gaps.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
                t4 = time.perf_counter()
                for name, dt in zip(cost, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                    cost[name] += dt
                seen += len(ids)
                differ += sum(tuple(c) != p for p, c in zip(py_state, state.reshape(-1, 3)))
                differ += sum((p[1] if p and p[0] else -1.0) != g for p, g in zip(py_lead, gaps))
        finally:
            sumo.close()
    print(f"vehicles read: {seen}; values that differ between the two ways: {differ}")
    for name, total in cost.items():
        print(f"{name:>18}: {total / max(seen, 1) * 1e6:.2f} µs a vehicle")


if __name__ == "__main__":
    main()
