"""tools/warp_aot.py: a CPU run leaves, for each module it launched, the CUBIN that a CUDA load of the same module
at the same launch block size looks up (Warp's own cache naming), so a GPU machine given the cache compiles
nothing for it: plain launches, launches with a block size and ``wp.launch_tiled`` (which resolves its block size
to 1 on the CPU before it calls ``launch``)."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKLOAD = '''
import json
import numpy as np
import warp as wp

@wp.kernel(module="unique")
def aot_probe_scale(x: wp.array(dtype=float), s: float):
    i = wp.tid()
    x[i] = x[i] * s

@wp.kernel(module="unique")
def aot_probe_tiled(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = x[i] + 1.0

@wp.kernel(module="unique")
def aot_probe_launch_tiled(x: wp.array2d(dtype=float)):
    t = wp.tile_load(x, shape=(1, 8))
    wp.tile_store(x, t + t)

x = wp.array(np.ones(8, np.float32), device="cpu")
wp.launch(aot_probe_scale, dim=8, inputs=[x, 2.0], device="cpu")  # a CUDA launch would run it at 256
wp.launch(aot_probe_tiled, dim=8, inputs=[x], device="cpu", block_dim=64)
assert np.allclose(x.numpy(), 3.0)  # the CPU results are the workload's own, untouched
# launch_tiled resolves block_dim to 1 on the CPU before calling launch: the CUDA build must still be at 32
y = wp.array(np.ones((1, 8), np.float32), device="cpu")
wp.launch_tiled(aot_probe_launch_tiled, dim=[1], inputs=[y], device="cpu", block_dim=32)
assert np.allclose(y.numpy(), 2.0)
paths = []
for kernel, bd in ((aot_probe_scale, 256), (aot_probe_tiled, 64), (aot_probe_launch_tiled, 32)):
    m = kernel.module
    name = m._get_compile_output_name(None, 90, arch_suffix="", use_ptx=False, block_dim=bd)
    paths.append(str(wp.config.kernel_cache_dir + "/" + m.get_module_identifier(block_dim=bd) + "/" + name))
print("PATHS " + json.dumps(paths))
'''


def test_cpu_launch_leaves_the_cubin_a_cuda_load_looks_up(tmp_path):
    script = tmp_path / "workload.py"
    script.write_text(WORKLOAD)
    cache = tmp_path / "cache"
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "warp_aot.py"), "--arch", "90", "--cache", str(cache),
                          "--tool", str(script)], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    paths = json.loads(next(ln for ln in out.stdout.splitlines() if ln.startswith("PATHS "))[6:])
    for p in paths:
        assert p.endswith(".sm90.cubin") and Path(p).is_file() and Path(p).stat().st_size > 1000, p
    # the CUDA binaries are named for the CUDA block sizes, not the CPU's 1
    assert len({Path(p).parent for p in paths}) == 3
    log = [json.loads(ln) for ln in (cache / "aot_sm90.jsonl").read_text().splitlines()]
    probes = {r["module"]: r for r in log if "aot_probe" in r["module"]}
    assert sorted(r["block_dim"] for r in probes.values()) == [32, 64, 256]
    assert all(r.get("compiled") for r in probes.values()), probes
    assert " 0 failed" in out.stdout, out.stdout[-500:]
