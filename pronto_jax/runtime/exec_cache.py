"""Compiled mission programs kept on disk as executables, so that a new process skips the
tracing as well as the XLA compile.

JAX's persistent compilation cache (set up in :mod:`pronto_jax`) saves the XLA compile,
but its key is the lowered program, so every process still traces and lowers the whole
solve first: about 3 s of CPU for Example 1's solve + verification on the benchmark
machine, more than the cache-warm rest of the plan.  This cache is keyed instead by what
determines the program without tracing it:

* the program (module and name of the jitted function) and its static arguments,
* the argument pytree: every leaf's path, shape and dtype, and every node's static
  data (the problem's functions included),
* the code: a hash of pronto_jax's own source files and the versions of jax, jaxlib and
  the libraries traced through (diffrax, equinox, lineax, optimistix, optax, numpy, interpax),
* the machine: backend, device kind and count, CPU model and flags, ``XLA_FLAGS``,
  ``EQX_ON_ERROR``, and the float64 setting.

A function in those keys must be named stably: either a module-level function of
pronto_jax (its source is in the hash), or one that carries a ``__pronto_key__`` string
(the mission functions of :func:`pronto_jax.missions.build.functions`, named by their
structure).  Anything else (a user's own current field or cost, an object without a
stable description) makes the program uncacheable here: it is traced as before (JAX's
persistent cache still saves its XLA compile).

Entries hold JAX's own executable serialisation, with what it was compiled with (the
versions, the machine, the XLA options: :func:`_environment`), its key, the custom-call
targets it calls into, and a SHA-256 of the whole entry (checked before anything in it is
read).  An entry is loaded only when all of that matches what loads it; one that is
truncated, corrupted, of another format or from another jax, jaxlib or machine is deleted
and its program compiled again, with one line on stderr (:func:`_load`).  Like JAX's cache,
the folder must be trusted (it is the user's own cache folder, ``PRONTO_JAX_CACHE``).

A loaded executable's custom calls must find their run-time ready.  jaxlib's CPU LAPACK
kernels (``lapack_dpotrf_ffi``, ``lapack_dtrsm_ffi``: the Cholesky factorisation and solves
of more than :data:`pronto_jax.core.linalg.CHOLESKY_FUSE_MAX` inputs, i.e. fleets of three
vehicles and more) look up SciPy's LAPACK only when a program using them is *lowered*
(``jaxlib.lapack.prepare_lapack_call``); a process that loads such a program without
lowering one called a null function pointer (a segmentation fault on the second run of
every fleet mission, with jax/jaxlib 0.10.2).  :func:`_runtime_ready` sets them up first.  Executables that JAX itself
loaded from its persistent cache are not re-serialised (this jaxlib's CPU client drops
their kernels when serialising them again); such a program is compiled once more, with a
compile option at its default value that only changes JAX's cache key, and then saved.
A program saved here is not written to JAX's cache as well (JAX's cache is still read).

Tracing pauses Python's garbage collector (:func:`collector_paused`), and programs started
in the background compile up to three at once (a plan's solve and verification, and its coarse
solve before them once that is compiled somewhere: :func:`pronto_jax.missions.programs.single_program`,
:func:`ready`; :func:`pronto_jax.missions.programs.prepare_single`), each with its own XLA options
(``start(options=)``, part of the key).  :func:`when_busy` tells a caller when the interpreter
starts waiting for XLA, so that other work can wait for that moment.
"""
from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import gc
import hashlib
import os
import pickle
import platform
import re
import sys
import threading
import time

import jax
import numpy as np

#: Bumped when the entry format changes.
FORMAT = 2
#: The first bytes of an entry; then the SHA-256 of the rest, then the rest (a pickle).
MAGIC = b"PRONTO-EXE\n"
_DIGEST = hashlib.sha256().digest_size
SUBDIR = "pronto-executables"

_LOCK = threading.Lock()
_MEMORY: dict = {}  # key -> executable, for this process
_HITS = threading.local()  # JAX's persistent-cache hits seen by this thread's compiles
#: What each lookup did, for tests and the benchmarks: "memory", "disk", "compiled", "uncacheable".
STATS = {"memory": 0, "disk": 0, "compiled": 0, "uncacheable": 0, "saved": 0}


class Uncacheable(Exception):
    """The program has no stable description (see the module docstring)."""


def _listener(event, **kw):
    if event == "/jax/compilation_cache/cache_hits":  # reported in the compiling thread
        _HITS.count = getattr(_HITS, "count", 0) + 1


def _hits() -> int:
    return getattr(_HITS, "count", 0)


_LISTENING = []


def listen() -> None:
    """Count JAX's persistent-cache hits (once a process; :func:`pronto_jax.runtime.setup.configure`)."""
    with _LOCK:
        if not _LISTENING:
            jax.monitoring.register_event_listener(_listener)
            _LISTENING.append(True)


def cache_dir():
    """The executables' folder (inside JAX's persistent cache folder), or None when that is off."""
    root = jax.config.jax_compilation_cache_dir
    if not root or os.environ.get("PRONTO_JAX_EXECUTABLE_CACHE", "1").lower() in ("0", "off", "false", "no"):
        return None
    return os.path.join(root, SUBDIR)


# -- stable descriptions -----------------------------------------------------------------------
def describe(obj) -> str:
    """A description of ``obj`` that is the same in every process, or :class:`Uncacheable`."""
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, enum.Enum):
        return f"{type(obj).__module__}.{type(obj).__qualname__}.{obj.name}"
    if isinstance(obj, (np.ndarray, np.generic)):
        a = np.asarray(obj)
        return f"ndarray:{a.dtype}{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}"
    if isinstance(obj, type):
        return _named(obj)
    if isinstance(obj, functools.partial):
        return f"partial({describe(obj.func)},{describe(obj.args)},{describe(obj.keywords)})"
    key = getattr(obj, "__pronto_key__", None)
    if isinstance(key, str):
        return key
    if callable(obj) and hasattr(obj, "__qualname__") and not dataclasses.is_dataclass(obj):
        return _named(obj)
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):  # NamedTuple
        return f"{_named(type(obj))}({','.join(describe(v) for v in obj)})"
    if isinstance(obj, (tuple, list)):
        return f"{type(obj).__name__}({','.join(describe(v) for v in obj)})"
    if isinstance(obj, dict):
        return "dict(" + ",".join(f"{describe(k)}={describe(v)}" for k, v in sorted(obj.items(), key=lambda kv: repr(kv[0]))) + ")"
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        fields = ",".join(f"{f.name}={describe(getattr(obj, f.name))}" for f in dataclasses.fields(obj))
        return f"{_named(type(obj))}({fields})"
    kind = type(obj)
    if kind.__module__.split(".")[0] in _LIBRARIES and not getattr(obj, "__dict__", None) \
            and not getattr(kind, "__slots__", None):  # a stateless marker (equinox's MISSING)
        return f"{_named(kind)}()"
    raise Uncacheable(f"no stable description of {type(obj).__name__}")


#: Libraries whose module-level functions and classes (pytree nodes: interpax's interpolator of a
#: moving obstacle's track is an equinox module) are named by module and name; their versions are in the key.
_LIBRARIES = ("numpy", "jax", "jaxlib", "interpax", "equinox")


def _named(obj) -> str:
    module, name = getattr(obj, "__module__", None) or "", getattr(obj, "__qualname__", "")
    if "<" not in name and (module == "builtins" or module.split(".")[0] in _LIBRARIES):
        return f"{module}.{name}"
    if module.split(".")[0] != "pronto_jax" or "<" in name:
        raise Uncacheable(f"{module}.{name} is not a module-level function or class of pronto_jax")
    return f"{module}.{name}"


def _tree(treedef) -> str:
    """The treedef's nodes and their static data, in a stable form."""
    if treedef.num_nodes == 1 and treedef.num_leaves == 1:
        return "*"
    data = treedef.node_data()
    kids = ",".join(_tree(c) for c in treedef.children())
    if data is None:
        return f"({kids})"
    kind, aux = data
    return f"{_named(kind)}[{describe(aux)}]({kids})"


def package_root() -> str:
    """The folder of the pronto_jax package (this module is in its ``runtime`` layer)."""
    return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def source_files() -> list:
    """Every Python source file of the pronto_jax package, in a fixed order: their contents are in
    every key (a program compiled by another version of any layer is never loaded)."""
    out = []
    for folder, dirs, files in sorted(os.walk(package_root())):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        out += [os.path.join(folder, name) for name in sorted(files) if name.endswith(".py")]
    return out


@functools.lru_cache(maxsize=1)
def _environment() -> str:
    """Code and machine: what else decides the compiled program."""
    from importlib import metadata

    h = hashlib.sha256()
    root = package_root()
    for path in source_files():
        h.update(os.path.relpath(path, root).encode())
        with open(path, "rb") as fh:
            h.update(fh.read())
    versions = []
    for dist in ("jax", "jaxlib", "diffrax", "equinox", "lineax", "optimistix", "optax", "numpy", "interpax"):
        try:
            versions.append(f"{dist}={metadata.version(dist)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{dist}=none")
    dev = jax.devices()[0]
    cpu = ""
    try:
        with open("/proc/cpuinfo") as fh:
            lines = [ln for ln in fh.read().splitlines() if ln.startswith(("model name", "flags"))]
        cpu = hashlib.sha256("\n".join(sorted(set(lines))).encode()).hexdigest()
    except OSError:
        cpu = platform.processor()
    return "|".join([f"format={FORMAT}", h.hexdigest(), *versions, platform.machine(), cpu,
                     f"{dev.platform}:{dev.device_kind}:{jax.device_count()}",
                     f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')}",
                     f"EQX_ON_ERROR={os.environ.get('EQX_ON_ERROR', '')}",
                     f"x64={jax.config.jax_enable_x64}"])


def key_of(fn, args, static, options=None) -> str:
    """The cache key of ``fn`` lowered at ``args`` with the keyword arguments ``static`` and
    compiled with the XLA options ``options`` (raises :class:`Uncacheable`)."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(args)
    parts = [_named_jit(fn), describe(dict(static)), _tree(jax.tree.structure(args))]
    if options:
        parts.append("options=" + describe(dict(options)))
    for path, leaf in leaves:
        a = leaf if hasattr(leaf, "dtype") else np.asarray(leaf)
        parts.append(f"{jax.tree_util.keystr(path)}:{a.dtype}{tuple(a.shape)}:"
                     f"{getattr(leaf, 'weak_type', False)}")
    parts.append(_environment())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _named_jit(fn) -> str:
    inner = getattr(fn, "__wrapped__", fn)
    key = getattr(inner, "__pronto_key__", None)
    return key if isinstance(key, str) else _named(inner)


# -- lookup --------------------------------------------------------------------------------------
class Pending:
    """A program being got: :meth:`result` gives ``(executable, seconds)``; ``out_info`` (the
    output shapes, ``jax.ShapeDtypeStruct`` s) is known at once, so the next program of a
    chain can be traced while this one compiles in a thread."""

    def __init__(self, t0, out_info, exe=None, future=None):
        self._t0, self.out_info, self._exe, self._future = t0, out_info, exe, future
        self._seconds = None if future is not None else time.perf_counter() - t0

    def result(self):
        if self._future is not None:
            if not self._future.done():
                _busy()  # the interpreter waits for XLA from here
            self._exe = self._future.result()
            self._future = None
            self._seconds = time.perf_counter() - self._t0
        return self._exe, self._seconds


_POOL = None
_WHEN_BUSY: list = []  # callbacks for the next time XLA takes over (when_busy)
_SAVES: list = []  # executables being written in the background (flush)


def when_busy(callback) -> None:
    """Call ``callback()`` once, the next time the interpreter waits for XLA: a caller about to
    wait for a program compiling in the background (:meth:`Pending.result`), a program compiled
    in the foreground, or one loaded from disk (run next).  Work started earlier, while a
    plan's programs are still being traced one after the other, would only take turns with
    those traces, which decide when the last compile can start.  ``callback`` runs in the
    caller's thread and should only start work: set an event, start a thread."""
    with _LOCK:
        _WHEN_BUSY.append(callback)


def _busy():
    with _LOCK:
        callbacks = _WHEN_BUSY[:]
        _WHEN_BUSY.clear()
    for cb in callbacks:
        cb()


def _compile_options(background: bool, options=None) -> dict:
    """XLA options for a program compiled here: the caller's ``options`` and, in the
    background (a plan's programs compile at once, in threads), on the CPU, LLVM's code
    generation in one piece (``xla_cpu_parallel_codegen_split_count = 1``) instead of split
    across threads, which are busy with the other programs: less compile CPU and a shorter cold
    start, the same code (BENCHMARKS.md, start-up)."""
    out = dict(options or {})
    if background and jax.default_backend() == "cpu":
        out.setdefault("xla_cpu_parallel_codegen_split_count", 1)
    return out


def _jax_cache_unwritten():
    """In this thread, JAX's persistent cache read but not written: for programs saved here,
    whose executable this cache loads first.  A second copy cost a serialisation, a
    compression and a file of its own (0.5 s of CPU for a plan's three programs)."""
    try:
        from jax._src import config as jax_config

        return jax_config.persistent_cache_min_compile_time_secs(float("inf"))
    except (ImportError, AttributeError, TypeError):  # a JAX without this setting
        return contextlib.nullcontext()


def _pool():
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor

        # three: a plan's coarse solve, full-grid solve and verification compile at once (two
        # workers left the verification, traced last, waiting for a solve's compile to end)
        _POOL = ThreadPoolExecutor(max_workers=3, thread_name_prefix="pronto-compile")
    return _POOL


def _abstract(out_info):
    """Output shapes as plain ``ShapeDtypeStruct`` s (no sharding or layout), for tracing the next program."""
    return jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=getattr(a, "weak_type", False)),
                        out_info)


_PAUSE_LOCK = threading.Lock()
_PAUSE = {"depth": 0, "was": False}  # pauses in force (any thread), and the collector's state before


@contextlib.contextmanager
def collector_paused():
    """Python's cyclic garbage collector paused (if it was on) for the block.

    Tracing a solve allocates a few hundred thousand short-lived objects, and each
    generation-2 collection they set off walks every object of the process (JAX, SciPy,
    matplotlib): without the pause, collections took an eighth of a cold start's main-thread
    CPU (BENCHMARKS.md, start-up).  Imports are the same (matplotlib's, in a thread).  What the block leaves is collected when the
    collector runs again.  Pauses may nest and overlap across threads: the collector is back
    in its earlier state when the last one ends.
    """
    with _PAUSE_LOCK:
        if _PAUSE["depth"] == 0:
            _PAUSE["was"] = gc.isenabled()
            gc.disable()
        _PAUSE["depth"] += 1
    try:
        yield
    finally:
        with _PAUSE_LOCK:
            _PAUSE["depth"] -= 1
            if _PAUSE["depth"] == 0 and _PAUSE["was"]:
                gc.enable()


def start(fn, args, static, *, background: bool = True, before_trace=None, options=None) -> Pending:
    """Start getting ``fn`` compiled for ``args`` (arrays or ``ShapeDtypeStruct`` s) with the
    static keyword arguments ``static``: from this process, from disk, or traced now and
    compiled in a thread (``background``; XLA's compile leaves the interpreter free, so the
    caller traces the next program meanwhile).  ``before_trace``: called first when the
    program has to be traced (found neither in this process nor on disk).  ``options``: XLA
    compiler options of this program (part of its key).  See :func:`compiled`."""
    from pronto_jax.runtime import setup

    setup.configure()  # the applications' set-up, if no application did it: the cache folder first
    listen()
    t0 = time.perf_counter()
    options = dict(options or {})
    key, mem_key = _keys(fn, args, static, options)
    with _LOCK:
        exe = _MEMORY.get(mem_key)
    if exe is not None:
        STATS["memory"] += 1
        p = Pending(t0, _abstract(exe.out_info), exe=exe)
        p._seconds = 0.0
        return p
    folder = cache_dir() if key is not None else None
    if key is None:
        STATS["uncacheable"] += 1
    path = os.path.join(folder, key + ".exe") if folder else None
    if path is not None:
        flush()
        exe = _load(path, args)
        if exe is not None:
            _busy()
            STATS["disk"] += 1
            with _LOCK:
                _MEMORY[mem_key] = exe
            return Pending(t0, _abstract(exe.out_info), exe=exe)
    with collector_paused():
        if before_trace is not None:
            before_trace()
        lowered = fn.lower(*args, **static)

    options = _compile_options(background, options)

    def work():
        with _jax_cache_unwritten() if path is not None else contextlib.nullcontext():
            hits = _hits()
            exe = lowered.compile(compiler_options=options) if options else lowered.compile()
            STATS["compiled"] += 1
            save = path
            if save is not None and _hits() != hits:  # from JAX's cache: not re-serialisable (see above)
                hits = _hits()
                exe = lowered.compile(compiler_options=dict(options, xla_embed_ir_in_executable=False))
                if _hits() != hits:
                    save = None
        with _LOCK:
            _MEMORY[mem_key] = exe
        if save is not None:
            if background:  # written once the caller has it: off the path to its first run
                with _LOCK:
                    _SAVES.append(_pool().submit(functools.partial(_save, save, exe, key)))
            else:
                _save(save, exe, key)
        return exe

    out_info = _abstract(lowered.out_info)
    if background:
        return Pending(t0, out_info, future=_pool().submit(work))
    _busy()
    return Pending(t0, out_info, exe=work())


def loaded() -> int:
    """How many programs this process holds (compiled here or loaded from disk)."""
    with _LOCK:
        return len(_MEMORY)


def ready(fn, args, static, options=None) -> bool:
    """Whether :func:`start` would get ``fn`` for ``args`` without compiling it: compiled in
    this process, or saved on disk (a file of its key; nothing is loaded or traced here)."""
    key, mem_key = _keys(fn, args, static, dict(options or {}))
    with _LOCK:
        if mem_key in _MEMORY:
            return True
    folder = cache_dir() if key is not None else None
    if folder is None:
        return False
    flush()  # a save in flight is a program on disk a moment later
    return os.path.exists(os.path.join(folder, key + ".exe"))


def compiled(fn, args, static):
    """``(executable, seconds)``: ``fn`` (a ``jax.jit`` function) ahead-of-time compiled for
    ``args`` with the static keyword arguments ``static``.

    Looked up in this process, then on disk; compiled (and saved) otherwise.  ``seconds``
    is the time spent here: 0 from memory, loading from disk, else tracing + compiling.
    """
    return start(fn, args, static, background=False).result()


def _keys(fn, args, static, options):
    """``(disk key or None when uncacheable, this process's key)`` of a program (:func:`start`,
    :func:`ready`)."""
    try:
        key = key_of(fn, args, static, options)
    except Uncacheable:
        key = None
    return key, (key if key is not None else _memory_key(fn, args, static, options))


def _memory_key(fn, args, static, options=None):
    leaves, tree = jax.tree.flatten(args)
    shapes = tuple((tuple(a.shape), a.dtype) if hasattr(a, "dtype") else (np.shape(a), jax.numpy.result_type(a))
                   for a in leaves)
    return (fn, tree, shapes, tuple(sorted(static.items())), tuple(sorted((options or {}).items())))


def flush() -> None:
    """Wait for the executables being written to disk: a program compiled in the background is
    saved after it is handed over (by a compile thread, while the caller runs it), so that the
    serialisation (0.05-0.13 s of CPU per solve program of Example 1) does not delay its first
    run.  Lookups on disk wait for them first; the compile threads finish them before the
    interpreter exits."""
    with _LOCK:
        saves = _SAVES[:]
        _SAVES.clear()
    for fut in saves:
        fut.result()


def _targets(exe) -> list:
    """The custom-call targets an executable calls (its optimised HLO's), sorted."""
    try:
        return sorted(set(re.findall(r'custom_call_target="([^"]+)"', exe.as_text())))
    except Exception:  # an executable without HLO text: treated as calling into anything
        return ["unknown"]


def _save(path, exe, key=None):
    from jax.experimental import serialize_executable

    from pronto_jax.runtime.io import atomic_path

    try:
        payload, _, out_tree = serialize_executable.serialize(exe)
        entry = dict(format=FORMAT, environment=_environment(), key=key or os.path.basename(path)[:-4],
                     targets=_targets(exe), payload=payload, out_tree=out_tree)
        body = pickle.dumps(entry, protocol=pickle.HIGHEST_PROTOCOL)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(MAGIC + hashlib.sha256(body).digest() + body)
        STATS["saved"] += 1
    except Exception as e:  # a full disk, an unwritable folder, an executable that cannot be serialised
        STATS["unsaved"] = STATS.get("unsaved", 0) + 1
        print(f"pronto_jax: the compiled program {os.path.basename(path)[:12]} was not saved to the cache "
              f"({type(e).__name__}: {str(e)[:80]}); a later process compiles it again", file=sys.stderr)


_RUNTIME = {"lapack": False}


def _runtime_ready(targets) -> None:
    """Set up the run-time of the custom calls ``targets`` before a loaded executable runs:
    jaxlib's CPU LAPACK kernels find SciPy's LAPACK only when a program calling them is lowered
    (see the module docstring).  0.1 s, once a process, and only for programs that need it."""
    if _RUNTIME["lapack"] or not any(t.startswith("lapack_") or t == "unknown" for t in targets):
        return
    try:
        from jax._src.lax import linalg as _linalg

        _linalg.initialize_lapack()
    except (ImportError, AttributeError):  # another jax: lowering a Cholesky does the same
        import jax.numpy as jnp

        jax.jit(jnp.linalg.cholesky).lower(jax.ShapeDtypeStruct((2, 2), jnp.float64))
    _RUNTIME["lapack"] = True


class _Rejected(Exception):
    """A cache entry that must not be loaded (why, in words)."""


def _read_entry(path) -> dict:
    """The entry at ``path``, checked against this process (raises :class:`_Rejected`, or
    ``FileNotFoundError``)."""
    with open(path, "rb") as fh:
        blob = fh.read()
    if not blob.startswith(MAGIC):
        raise _Rejected("not an entry of this format")
    digest, body = blob[len(MAGIC):len(MAGIC) + _DIGEST], blob[len(MAGIC) + _DIGEST:]
    if len(digest) != _DIGEST or hashlib.sha256(body).digest() != digest:
        raise _Rejected("truncated or corrupted (its checksum does not match)")
    try:
        entry = pickle.loads(body)
    except Exception as e:
        raise _Rejected(f"unreadable ({type(e).__name__})") from None
    if not isinstance(entry, dict) or entry.get("format") != FORMAT:
        raise _Rejected("of another entry format")
    if entry.get("key") != os.path.basename(path)[:-4]:
        raise _Rejected("saved under another program's key")
    theirs, ours = str(entry.get("environment", "")).split("|"), _environment().split("|")
    if theirs != ours:
        diff = [f"{a} (here {b})" for a, b in zip(theirs, ours) if a != b] or ["another environment"]
        raise _Rejected("compiled with " + ", ".join(d if len(d) < 80 else d[:77] + "..." for d in diff[:2]))
    return entry


def _load(path, args):
    """The executable saved at ``path``, or None: not there, or rejected (deleted, with one
    line on stderr, so that its program is compiled and saved again)."""
    from jax.experimental import serialize_executable

    try:
        entry = _read_entry(path)
        _runtime_ready(entry.get("targets", ["unknown"]))
        in_tree = jax.tree.structure((tuple(args), {}))
        return serialize_executable.deserialize_and_load(entry["payload"], in_tree, entry["out_tree"])
    except FileNotFoundError:
        return None
    except Exception as e:
        why = str(e) if isinstance(e, _Rejected) else f"not loadable ({type(e).__name__}: {str(e)[:80]})"
        print(f"pronto_jax: the cached program {os.path.basename(path)[:12]} is {why}; compiling it again",
              file=sys.stderr)
        _discard(path)
        return None


def _discard(path):
    try:
        os.unlink(path)
    except OSError:
        pass


def clear_memory():
    """Forget this process's executables (tests: the next lookup goes to disk)."""
    with _LOCK:
        _MEMORY.clear()
