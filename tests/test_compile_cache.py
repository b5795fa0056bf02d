"""The command line's persistent compilation cache (``jaxtrack.compile_cache``)."""

import subprocess
import sys

import jax
import pytest

from jaxtrack import compile_cache


@pytest.fixture
def restore_jax_cache():
    before = jax.config.jax_compilation_cache_dir
    yield
    jax.config.update("jax_compilation_cache_dir", before)


def test_enable_points_jax_at_the_directory(tmp_path, monkeypatch, restore_jax_cache):
    monkeypatch.delenv("JAXTRACK_NO_COMPILE_CACHE", raising=False)
    d = compile_cache.enable(tmp_path / "xla")
    assert d == tmp_path / "xla" and d.is_dir()
    assert jax.config.jax_compilation_cache_dir == str(d)
    assert jax.config.jax_persistent_cache_min_compile_time_secs == compile_cache.MIN_COMPILE_S


def test_cache_dir_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("JAXTRACK_COMPILE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compile_cache.cache_dir() == tmp_path / "jaxtrack" / "xla"
    monkeypatch.setenv("JAXTRACK_COMPILE_CACHE", str(tmp_path / "mine"))
    assert compile_cache.cache_dir() == tmp_path / "mine"


def test_off_by_environment_or_when_the_directory_cannot_be_made(tmp_path, monkeypatch, restore_jax_cache):
    before = jax.config.jax_compilation_cache_dir
    monkeypatch.setenv("JAXTRACK_NO_COMPILE_CACHE", "1")
    assert compile_cache.enable(tmp_path / "a") is None and not (tmp_path / "a").exists()
    monkeypatch.delenv("JAXTRACK_NO_COMPILE_CACHE")
    (tmp_path / "file").write_text("x")
    assert compile_cache.enable(tmp_path / "file" / "xla") is None   # parent is a file
    assert jax.config.jax_compilation_cache_dir == before


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
    """Two interpreters compile the same program: the first misses and writes, the second
    hits (JAX's own debug log of the cache says which)."""
    code = ("import logging, sys, jax, jax.numpy as jnp; from jaxtrack import compile_cache;"
            "logging.basicConfig(level=logging.WARNING);"
            "logging.getLogger('jax._src.compiler').setLevel(logging.DEBUG);"
            "compile_cache.MIN_COMPILE_S = 0.0; compile_cache.enable(sys.argv[1]);"
            "f = lambda x: [x := jnp.sin(x) * 1.01 + jnp.cos(x[::-1]) for _ in range(50)][-1];"
            "jax.jit(f).lower(jnp.ones(64)).compile()")
    env = {"JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    logs = [subprocess.run([sys.executable, "-c", code, str(tmp_path / "c")], check=True, env=env, timeout=120,
                           capture_output=True, text=True).stderr for _ in range(2)]
    assert "CACHE MISS for 'jit__lambda'" in logs[0]
    assert "cache hit for 'jit__lambda'" in logs[1]
    assert len([p for p in (tmp_path / "c").iterdir() if "jit__lambda" in p.name]) == 1
