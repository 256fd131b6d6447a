"""C code of a manifold's Functions: generate, compile, load.

Loading a shared library runs its code. The functions here load only the
library they have just compiled, or a path the caller names explicitly, never
a path taken from a config file or from data.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Iterable, Sequence

import casadi as ca

from . import kernels
from .errors import CodegenError, CompilerNotFoundError, UnsafePathError

# -fno-semantic-interposition: a library's calls of its own helpers (CasADi's casadi_sq, casadi_fmax,
# ...) bind inside it and are inlined, rather than going through the PLT as calls that another
# library could replace.
CFLAGS = ("-O2", "-fPIC", "-shared", "-fno-semantic-interposition")
# The user's rows and their derivatives (the Functions manifold._UserRows holds, under these names)
# compile at -O1 where their C is LARGE_FUNCTION_LINES lines or more (about an instruction a line).
# gcc -O2's passes over one function (partial redundancy elimination, register allocation over
# thousands of live temporaries) grow faster than its size, and CasADi has eliminated the common
# subexpressions already: the symbolic Jacobian of 50 joints x 10 rows, 26k instructions, compiles in
# 7.4 s at -O1 against 23.8 s, and runs as fast (benchmarks/jacobian_forms.py). Not the maps' linear
# algebra: the 7-joint unrolled maps and the arm's polar kernel (10k to 24k lines) ran 1.04x to 1.26x
# slower at -O1 (benchmarks/step_profile.py --before, results/benchmarks/step_profile_o1_linear_algebra.json).
USER_ROWS_FUNCTIONS = frozenset({"e", "jacobians", "drift"})
LARGE_FUNCTION_LINES = 10000
_LARGE_ATTRIBUTE = """/* The user's rows' large Functions compile at -O1 (roscom_opt.codegen.USER_ROWS_FUNCTIONS). */
#if defined(__GNUC__) && !defined(__clang__)
#define ROSCOM_LARGE_FUNCTION __attribute__((optimize("O1")))
#else
#define ROSCOM_LARGE_FUNCTION
#endif
"""


_C_IDENTIFIER = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
_C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary".split())


def check_name(name: str) -> str:
    """``name`` if it is a C identifier (ASCII, not a keyword, no leading underscore), else UnsafePathError."""
    if not isinstance(name, str) or not _C_IDENTIFIER.fullmatch(name) or name in _C_KEYWORDS:
        raise UnsafePathError(f"the generated name (--name) must be a C identifier: an ASCII letter, then letters, "
                              f"digits or _, not a C keyword; got {name!r}")
    return name


def inside(directory: Path, filename: str) -> Path:
    target = (directory / filename).resolve()
    if target.parent != directory.resolve():
        raise UnsafePathError(f"{filename!r} would be written outside {str(directory)!r}")
    return target


def generate(functions: Iterable[ca.Function], directory, name: str = "roscom_manifold", prefix: str = "") -> Path:
    """Write ``name.c`` and ``name.h`` with every Function (same names) into ``directory``.

    ``prefix`` goes before CasADi's own exported helpers (``casadi_version``, ...), so that two
    generated files link into one program.
    """
    name = check_name(name)
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    source = inside(directory, f"{name}.c")
    inside(directory, f"{name}.h")
    options = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"}
    if prefix:
        options["prefix"] = prefix
    gen = ca.CodeGenerator(f"{name}.c", options)
    for fn in functions:
        gen.add(fn)
    try:
        gen.generate(str(directory.resolve()) + os.sep)
    except RuntimeError as exc:
        raise CodegenError(f"casadi could not generate C for {name!r} in {str(directory)!r}: {exc}") from exc
    source.write_text(large_functions_at_o1(kernels.substitute(source.read_text())))
    return source


def large_functions_at_o1(text: str) -> str:
    """``text`` (generated C) with each of the user's rows' Functions of ``LARGE_FUNCTION_LINES`` lines or more
    marked for -O1 (``USER_ROWS_FUNCTIONS``)."""
    marked = kernels.DEFINITION.sub(
        lambda found: found[0].replace("static int", "ROSCOM_LARGE_FUNCTION static int", 1)
        if found["name"] in USER_ROWS_FUNCTIONS and found["body"].count("\n") >= LARGE_FUNCTION_LINES
        else found[0], text)
    if marked == text:
        return text
    at = kernels.DEFINITION.search(text).start()  # the marks lie inside the definitions, after their starts
    return marked[:at] + _LARGE_ATTRIBUTE + "\n" + marked[at:]


def write_example(functions: Iterable[ca.Function], directory, function: str = "velocity_map",
                  name: str = "roscom_manifold") -> Path:
    """Generate the C of ``functions`` plus a standalone ``main.c`` and ``Makefile`` calling ``function``.

    The example reads the Function's inputs from stdin and prints its outputs
    (or times ``--bench N`` calls with ``clock_gettime``): the way a controller
    links and calls the generated code, with all memory allocated up front.
    """
    functions = list(functions)
    if function not in {fn.name() for fn in functions}:
        raise CodegenError(f"no Function named {function!r} to call; have {[fn.name() for fn in functions]}")
    directory = Path(directory)
    generate(functions, directory, name)
    templates = Path(__file__).with_name("templates")
    main = (templates / "controller_main.c").read_text()
    main = main.replace("@HEADER@", f"{name}.h").replace("@FUNCTION@", check_name(function))
    inside(directory, "main.c").write_text(main)
    makefile = (templates / "Makefile").read_text().replace("@NAME@", name)
    inside(directory, "Makefile").write_text(makefile)
    return directory / "Makefile"


def find_compiler() -> str:
    """``$CC`` if set, else the first of cc, gcc, clang on PATH."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for cand in candidates:
        path = shutil.which(cand)
        if path:
            return path
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {', '.join(candidates)}); install gcc or set $CC, "
        "or keep the interpreted path (compiled=False)")


def compile_shared(sources: Path | Sequence[Path], output: Path | None = None, include: Path | None = None) -> Path:
    """Compile generated ``.c`` files into one shared library (beside the first, or at ``output``)."""
    sources = [Path(sources)] if isinstance(sources, (str, Path)) else [Path(p) for p in sources]
    output = Path(output) if output else sources[0].with_suffix(".so")
    cmd = [find_compiler(), *CFLAGS, *(["-I", str(include)] if include else []), *map(str, sources),
           "-o", str(output), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        shown = ", ".join(repr(str(p)) for p in sources)
        raise CodegenError(f"compiling {shown} failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return output


def load(library, names: Iterable[str]) -> dict[str, ca.Function]:
    """Load the named Functions from an explicitly given shared library."""
    library = Path(library)
    if not library.is_file():
        raise CodegenError(f"generated library {str(library)!r} does not exist")
    loaded = {}
    for fname in names:
        try:
            loaded[fname] = ca.external(fname, str(library))
        except RuntimeError as exc:
            raise CodegenError(f"could not load {fname!r} from {str(library)!r}: {exc}") from exc
    return loaded


def cache_dir() -> Path:
    root = os.environ.get("ROSCOM_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "roscom_opt")
    return Path(root)


def compile_functions(functions: dict[str, ca.Function], name: str = "roscom_manifold",
                      directory=None) -> dict[str, ca.Function]:
    """Generate, compile and load ``functions``; reuse a cached library with the same source.

    The cache key is the hash of the generated C and the compiler's flags, so a changed constraint,
    a new casadi version or other flags compile afresh and a stale library is never loaded.
    """
    staging = Path(directory) if directory else cache_dir() / "staging" / f"{os.getpid()}"
    source = generate(functions.values(), staging, name)
    digest = hashlib.sha256(source.read_bytes() + repr(CFLAGS).encode()).hexdigest()[:16]
    target_dir = (Path(directory) if directory else cache_dir() / digest)
    target_dir.mkdir(parents=True, exist_ok=True)
    library = target_dir / f"{name}.so"
    if not library.is_file():
        tmp = target_dir / f".{name}.{os.getpid()}.so"
        compile_shared(source, tmp)
        os.replace(tmp, library)  # atomic: a concurrent loader never sees a half-written library
    if not directory:
        shutil.rmtree(staging, ignore_errors=True)
    return load(library, functions)
