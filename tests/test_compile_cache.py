"""The entry points' persistent compilation cache: where it goes, how it is turned off, and that
a compiled program lands on disk (in a subprocess: the tests themselves never use the cache)."""

import subprocess
import sys
from pathlib import Path

from gr2jax.compile_cache import DEFAULT_DIR, ENV, cache_dir, enable_compilation_cache

ROOT = Path(__file__).resolve().parents[1]


def test_the_environment_picks_the_directory_or_turns_the_cache_off(tmp_path):
    assert cache_dir({}) == DEFAULT_DIR.expanduser()
    assert cache_dir({ENV: str(tmp_path)}) == tmp_path
    for off in ("0", "off", "", " OFF "):
        assert cache_dir({ENV: off}) is None
        assert enable_compilation_cache({ENV: off}) is None


def test_a_directory_that_cannot_be_made_leaves_the_cache_off(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    assert enable_compilation_cache({ENV: str(blocker / "cache")}) is None
    assert "compilation cache off" in capsys.readouterr().out


def test_entry_points_turn_it_on_only_when_run_as_scripts():
    for script in sorted((ROOT / "experiments").glob("*.py")):
        text = script.read_text()
        assert text.count("enable_compilation_cache()") == 1, script.name
        assert text.index('if __name__ == "__main__":') < text.index(
            "enable_compilation_cache()"
        ), f"{script.name}: importing it (as the tests do) must not turn the cache on"


def test_a_compiled_program_is_written_to_the_cache(tmp_path):
    program = (
        "import gr2jax, jax, jax.numpy as jnp\n"
        "from gr2jax.compile_cache import enable_compilation_cache\n"
        f"print(enable_compilation_cache({{'{ENV}': '{tmp_path}'}}))\n"
        # A program that takes well over MIN_COMPILE_SECONDS to compile on any CPU.
        "f = jax.jit(lambda k: sum(jax.random.truncated_normal(jax.random.fold_in(k, i), -2, 2,"
        " (64 + i,)).sum() for i in range(12)))\n"
        "print(float(f(jax.random.key(0))))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", program], capture_output=True, text=True, timeout=300, check=True
    )
    assert str(tmp_path) in out.stdout
    assert any(p.is_file() for p in tmp_path.rglob("*")), "nothing was written to the cache"
