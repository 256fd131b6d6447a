"""Hand-written C for the compact maps' linear algebra, in place of CasADi's generated code.

A *kernel* is a CasADi Function named ``rk_<kind>_<sizes>`` (built in :mod:`roscom_opt.compact`):
its CasADi definition is what the interpreted path evaluates, and its meaning. CasADi's own C for
such a Function is straight-line code (gcc's time on it grows faster than its size) or a chain of
calls that copy their operands (0.1 to 0.8 GFlop/s); :func:`substitute` replaces the body of every
kernel in a generated file by a call of the loops in ``templates/kernels.c``, which compute the same
in the same order up to round-off, with the sizes as constants and small scratch arrays on the
stack (no heap). Functions that only a replaced body called are removed with it, so that the file
stays warning-free under ``-Wall -Wextra -Werror``.
"""
from __future__ import annotations

import re
from pathlib import Path

import casadi as ca

from .errors import CodegenError

PREFIX = "rk_"
_SOURCE = Path(__file__).with_name("templates") / "kernels.c"
# One generated Function: its signature comment, its definition, its body up to the closing brace.
DEFINITION = re.compile(
    r"/\* (?P<name>\w+):\([^\n]*\)->\([^\n]*\) \*/\n"
    r"static int (?P<symbol>\w+)\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
    r"casadi_real\* w, int mem\) \{\n(?P<body>.*?)\n\}\n", re.S)
_CONSTANT = re.compile(r"static const casadi_(?:int|real) (?P<symbol>\w+)\[\d+\] = ?\s*\{[^}]*\};\n")


def name(kind: str, *sizes: int) -> str:
    """The Function name of a kernel: its kind and its sizes, from which its C call is written."""
    return PREFIX + kind + "".join(f"_{int(s)}" for s in sizes)


def function(kind: str, sizes: tuple, inputs, outputs, names_in, names_out) -> ca.Function:
    """A kernel: ``inputs -> outputs`` (its definition), named so that :func:`substitute` finds it."""
    return ca.Function(name(kind, *sizes), inputs, outputs, names_in, names_out)


def _sections() -> dict[str, str]:
    """``templates/kernels.c`` cut at its ``/* @name`` markers: the common part and one kernel each."""
    parts = re.split(r"^/\* @(\w+)", _SOURCE.read_text(), flags=re.M)
    return {parts[i]: parts[i + 1].split("*/\n", 1)[1] if parts[i] == "common" else "/*" + parts[i + 1]
            for i in range(1, len(parts), 2)}


def _instance(kernel: str, sections: dict[str, str]) -> str:
    """The C of one kernel Function: its template section with the sizes in its name as constants."""
    parts = kernel[len(PREFIX):].split("_")
    numbers = [p for p in parts if p.isdigit()]
    kind = "_".join(p for p in parts if not p.isdigit())
    sizes = {"lowrank_factor": ("RK_M", "RK_N"), "lowrank_solve": ("RK_M", "RK_N", "RK_K"),
             "lowrank_project": ("RK_M", "RK_N", "RK_K"), "polar": ("RK_NZ", "RK_K", "RK_IT"),
             "rowspace_polar": ("RK_M", "RK_NZ", "RK_K", "RK_IT")}.get(kind)
    if sizes is None or len(sizes) != len(numbers):
        raise CodegenError(f"no C kernel for the Function {kernel!r} (roscom_opt/templates/kernels.c)")
    text = sections["lowrank_solve" if kind == "lowrank_project" else kind]
    text = text.replace(f"rk_lowrank_solve_RK_SIZES", f"rk_{kind}_RK_SIZES")
    text = text.replace("RK_PROJECT", str(int(kind == "lowrank_project"))).replace("RK_SIZES", "_".join(numbers))
    for token, value in zip(sizes, numbers):
        text = re.sub(rf"\b{token}\b", value, text)
    return text


def substitute(text: str) -> str:
    """``text`` (CasADi's generated C) with every kernel's body replaced by a call of its hand-written loops."""
    found: list[str] = []

    def body(match: re.Match) -> str:
        if not match["name"].startswith(PREFIX):
            return match[0]
        found.append(match["name"])
        head = match[0][:match.start("body") - match.start()]
        return head + f"  (void)iw; (void)w; (void)mem;\n  return {match['name']}(arg, res);\n}}\n"

    text = DEFINITION.sub(body, text)
    if not found:
        return text
    text = _without_unused(text)
    sections = _sections()
    code = sections["common"] + "".join(_instance(k, sections) for k in dict.fromkeys(found))
    # The kernels' loops go before the first generated Function (after CasADi's helpers).
    first = DEFINITION.search(text)
    return text[:first.start()] + code + "\n" + text[first.start():]


def _without_unused(text: str) -> str:
    """Remove static Functions, sparsity patterns and constants that nothing references any more."""
    while True:
        removed = False
        for pattern in (DEFINITION, _CONSTANT):
            for match in list(pattern.finditer(text)):
                symbol = match["symbol"]
                define = f"#define {symbol} CASADI_PREFIX({symbol[len('casadi_'):]})\n"
                uses = len(re.findall(rf"\b{symbol}\b", text)) - len(re.findall(rf"\b{symbol}\b", match[0]))
                if uses == (1 if define in text else 0):
                    text = text.replace(match[0], "", 1).replace(define, "", 1)
                    removed = True
        if not removed:
            return text
