# Offscreen rendering (train.py eval --video) needs a headless GL backend, fixed when mujoco is imported;
# where libEGL is missing, mujoco would fail to import with it, so the render tests then report that.
import ctypes.util  # noqa: E402
import os
import tempfile

if ctypes.util.find_library("EGL"):
    os.environ.setdefault("MUJOCO_GL", "egl")

# Many tests (and the train.py processes they start) compile the same tiny training program: JAX's
# persistent cache, fresh for each pytest run and shared by its xdist workers, compiles it once. Set before
# jax is imported.
_run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID")
if _run_id:
    _cache = os.path.join(tempfile.gettempdir(), f"rlfd-test-jax-cache-{_run_id}")
    os.makedirs(_cache, exist_ok=True)
else:
    _cache = tempfile.mkdtemp(prefix="rlfd-test-jax-cache-")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
# Unoptimised XLA code: the suite's programs are compiled far more than they run (compiling about a
# quarter faster, measured on two of its files), and XLA CPU's older emitters, which halve the compile
# again. They miscompile the off-policy learners' update (docs/performance.md §3.6), whose programs
# compile with the fusion emitters (OffPolicy.cpu_compiler_options; a test's own jit: xla_options.py).
# Every process the tests start inherits the flags, so runs compared bitwise are compiled alike.
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "")
    + " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
    + " --xla_cpu_use_fusion_emitters=false"
).strip()
# The CLI's own XLA CPU setting (rlfd.cli.set_xla_cpu_flags), so that runs in this process and
# the train.py processes the tests start compile alike.
from rlfd.cli import set_xla_cpu_flags  # noqa: E402

set_xla_cpu_flags()

import pytest  # noqa: E402

# A real peg-insertion run with a budget of seconds: 2 seeds x 3 chunks.
TINY = [
    "--num-envs",
    "16",
    "--num-minibatches",
    "4",
    "--unroll-length",
    "10",
    "--episode-length",
    "20",
    "--num-timesteps",
    "480",
    "--num-evals",
    "3",
    "--eval-episodes",
    "8",
    "--demo-duration",
    "2.2",
]


@pytest.fixture(autouse=True)
def _in_a_temporary_directory(tmp_path, monkeypatch):
    """Every test runs in its own empty directory: a user's runs/latest (train.py's default --out) in the
    checkout must not change what a test sees, and no test writes into the checkout."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="session")
def tiny_args():
    return list(TINY)


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """The finished tiny run (with TensorBoard logs) that several test files inspect; do not modify it."""
    from rlfd import cli

    out = tmp_path_factory.mktemp("run")
    assert cli.main(TINY + ["--out", str(out), "--seeds", "2", "--tensorboard"]) == 0
    return out


# The longest tests first, so that neither worker is left running one of them alone at the end.
LONGEST_FIRST = (
    "test_sharding.py",
    "test_reliability.py",
    "test_benchmarks.py",
    "test_policy.py",
    "test_train.py",
    "test_user_task.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
