"""Rewriting the expression graph of an SX function to fewer operations.

:func:`fewer_operations` rewrites an SX :class:`casadi.Function` into one that computes the same
outputs (to rounding) with fewer instructions, so that the C code generated from it
(:func:`wmr_symbolic.engines.codegen.generate_c`, one statement per instruction) is shorter;
:func:`wmr_symbolic.engines.codegen.count_c_statements` counts what reaches the generated body.
The rewrites work on the instruction list of the function (:class:`_Graph`): linear
combinations collected (:func:`_fold_linear`, with :class:`_Lin`), product chains reassociated
(:func:`_reassociate_products`) and sums of products refactored (:func:`_factor_sums`).

:func:`casadi_simplification` sets CasADi's process-wide on-the-fly simplification for a block
and restores the caller's setting on exit; the rewrites need it switched off while they build
shared reciprocals.  Like :mod:`wmr_symbolic.engines.codegen` this module knows nothing about the
wheeled mobile robot.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from contextlib import contextmanager

from wmr_symbolic.core.errors import WMRInputError, WMRTypeError

__all__ = ["fewer_operations", "casadi_simplification"]

_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def _casadi():
    import casadi
    return casadi


@contextmanager
def casadi_simplification(enabled: bool) -> Iterator[None]:
    """CasADi's on-the-fly simplification set to ``enabled`` inside a ``with`` block.

    ``casadi.GlobalOptions.setSimplificationOnTheFly`` is a process-wide switch (with it on,
    CasADi simplifies ``x * (1/d)`` to ``x / d`` while an expression is built).  The setting
    found on entry is restored on exit, also when the block raises.

    Parameters
    ----------
    enabled : bool
        The setting inside the block.

    Raises
    ------
    wmr_symbolic.core.errors.WMRTypeError
        ``enabled`` is not a bool.
    """
    if not isinstance(enabled, bool):
        raise WMRTypeError(f"enabled: expected True or False, found {enabled!r}")
    options = _casadi().GlobalOptions
    old = options.getSimplificationOnTheFly()
    options.setSimplificationOnTheFly(enabled)
    try:
        yield
    finally:
        options.setSimplificationOnTheFly(old)


class _Graph:
    """The instruction list of an SX function, with value ids instead of work registers.

    Value ``k`` is the result of instruction ``k``; ``args[k]`` are the value ids it reads,
    ``uses[k]`` how often value ``k`` is read (outputs included), ``const[k]`` the number of a
    finite constant, ``place[k]`` the ``(input, nonzero)`` of an input instruction and the
    ``(output, nonzero)`` of an output instruction.
    """

    def __init__(self, f):
        ca = _casadi()
        n = f.n_instructions()
        self.f = f
        self.op = [int(f.instruction_id(k)) for k in range(n)]
        self.args, self.place, self.const = [], {}, {}
        self.uses = [0] * n
        self.users = [[] for _ in range(n)]
        reg = {}
        for k, op in enumerate(self.op):
            ii = [int(v) for v in f.instruction_input(k)]
            oo = [int(v) for v in f.instruction_output(k)]
            if op == ca.OP_CONST:
                a = []
                v = float(f.instruction_constant(k))
                if v == v and abs(v) != float("inf"):
                    self.const[k] = v
            elif op == ca.OP_INPUT:
                a = []
                self.place[k] = (ii[0], ii[1])
            elif op == ca.OP_OUTPUT:
                a = [reg[ii[0]]]
                self.place[k] = (oo[0], oo[1])
            else:
                a = [reg[r] for r in ii]
            self.args.append(a)
            for v in a:
                self.uses[v] += 1
                self.users[v].append(k)
            if op != ca.OP_OUTPUT:
                reg[oo[0]] = k

    def leaf(self, k, ins):
        """The SX of a constant or input instruction (``None`` for other instructions)."""
        ca = _casadi()
        if self.op[k] == ca.OP_CONST:
            return ca.SX(float(self.f.instruction_constant(k)))
        if self.op[k] == ca.OP_INPUT:
            i, nz = self.place[k]
            return ins[i].nz[nz]
        return None

    @staticmethod
    def apply(op, xs):
        ca = _casadi()
        return ca.SX.unary(op, xs[0]) if len(xs) == 1 else ca.SX.binary(op, xs[0], xs[1])

    def rebuild(self, ins, sx: dict, rewritten, node, *, read=None) -> list:
        """The outputs rebuilt instruction by instruction, the values kept in ``sx``.

        Constants and inputs become their SX (``ins``: the inputs of the new function), an
        output reads ``read(value id)`` (default: ``sx``), an instruction ``k`` in ``rewritten``
        (``None``: every one) is ``node(k)`` (``None``: no value set here, it is part of its
        single user's rewrite or ``node`` set it) and any other one applies its operation to
        the rebuilt arguments.
        """
        ca = _casadi()
        read = sx.__getitem__ if read is None else read
        outs = [ca.SX.zeros(self.f.sparsity_out(j)) for j in range(self.f.n_out())]
        for k, op in enumerate(self.op):
            a = self.args[k]
            leaf = self.leaf(k, ins)
            if leaf is not None:
                sx[k] = leaf
            elif op == ca.OP_OUTPUT:
                j, nz = self.place[k]
                outs[j].nz[nz] = read(a[0])
            elif rewritten is None or k in rewritten:
                e = node(k)
                if e is not None:
                    sx[k] = e
            else:
                sx[k] = self.apply(op, [sx[v] for v in a])
        return outs


class _Lin:
    """A linear combination ``c0 + sum_g (sum_b coef_b * b) / d_g`` of graph values.

    ``groups`` maps a denominator (a value id, or ``None`` for no denominator) to the terms
    ``{base key: coefficient}``; the base key ``"1"`` is the constant one inside a group.
    Insertion order is kept, so every rewrite is deterministic.
    """

    ONE = "1"
    __slots__ = ("c0", "groups")

    def __init__(self, c0=0.0, groups=None):
        self.c0 = float(c0)
        self.groups = groups if groups is not None else {}

    @classmethod
    def base(cls, key):
        return cls(0.0, {None: {key: 1.0}})

    def scaled(self, c):
        return _Lin(self.c0 * c, {g: {b: v * c for b, v in t.items()}
                                  for g, t in self.groups.items()})

    def plus(self, other, sign=1.0):
        groups = {g: dict(t) for g, t in self.groups.items()}
        for g, t in other.groups.items():
            tg = groups.setdefault(g, {})
            for b, v in t.items():
                tg[b] = tg.get(b, 0.0) + sign * v
        groups = {g: {b: v for b, v in t.items() if v != 0.0} for g, t in groups.items()}
        return _Lin(self.c0 + sign * other.c0, {g: t for g, t in groups.items() if t})

    def single(self):
        """``(coef, key)`` if this is ``coef * key`` (one term, no constant, no denominator)."""
        if self.c0 == 0.0 and list(self.groups) == [None] and len(self.groups[None]) == 1:
            (key, coef), = self.groups[None].items()
            return coef, key
        return None

    @staticmethod
    def _terms_cost(terms):
        mags = {abs(v) for v in terms.values()}
        if len(terms) > 1 and len(mags) == 1:          # m * (b1 +- b2 ...)
            cost = len(terms) - 1 + (0 if mags == {1.0} else 1)
        else:
            cost = sum(1 for v in terms.values() if abs(v) != 1.0) + len(terms) - 1
        if all(v < 0 for v in terms.values()):
            cost += 1                                   # a negation
        return cost

    def cost(self):
        """Operations needed to evaluate the combination from its bases."""
        cost = max(0, len(self.groups) - 1) + (1 if self.c0 != 0.0 else 0)
        for g, t in self.groups.items():
            cost += self._terms_cost(t) + (0 if g is None else 1)
        return cost

    def build(self, get, divide):
        """The SX of the combination; ``get(key)`` gives a base, ``divide(num, d)`` divides."""
        ca = _casadi()

        def term(b):
            return ca.SX(1.0) if b == self.ONE else get(b)

        total = None
        for g, terms in self.groups.items():
            items = list(terms.items())
            mags = {abs(v) for _, v in items}
            s = None
            if len(items) > 1 and len(mags) == 1:
                m = mags.pop()
                pos = [b for b, v in items if v > 0]
                neg = [b for b, v in items if v < 0]
                sign = 1.0
                if not pos:
                    pos, neg, sign = neg, [], -1.0
                for b in pos:
                    s = term(b) if s is None else s + term(b)
                for b in neg:
                    s = s - term(b)
                if m != 1.0:
                    s = (sign * m) * s
                elif sign < 0:
                    s = -s
            else:
                for b, v in sorted(items, key=lambda it: 0 if it[1] > 0 else 1):
                    t = term(b) if abs(v) == 1.0 else v * term(b)
                    neg = v == -1.0
                    if s is None:
                        s = -t if neg else t
                    else:
                        s = s - t if neg else s + t
            if g is not None:
                s = divide(s, g)
            total = s if total is None else total + s
        if total is None:
            return ca.SX(self.c0)
        return total + self.c0 if self.c0 != 0.0 else total


def _fold_linear(g: _Graph, ins, *, reciprocal_of=frozenset(), divisions=None) -> list:
    """Outputs of ``g`` with linear combinations collected (see :func:`fewer_operations`).

    ``reciprocal_of``: denominators divided by as ``num * (1/d)`` with one shared ``1/d``;
    ``divisions``: a dict that receives the number of divisions built per denominator.
    """
    ca = _casadi()
    sx, best, deep, inv = {}, {}, {}, {}
    synthetic = iter(range(1 << 62))

    def get(key):
        if key not in sx:
            sx[key] = best[key].build(get, divide)
        return sx[key]

    def divide(num, d):
        if divisions is not None:
            divisions[d] = divisions.get(d, 0) + 1
        if d not in reciprocal_of:
            return num / get(d)
        if d not in inv:
            inv[d] = ca.SX.unary(ca.OP_INV, get(d))
        # with simplification on, CasADi turns x * (1/d) back into x / d
        with casadi_simplification(False):
            return ca.SX.binary(ca.OP_MUL, num, inv[d])

    def pending(v):
        """Operations still needed if the single-use value ``v`` is used as a base."""
        return best[v].cost() if (v in best and g.uses[v] == 1 and v not in sx) else 0

    def options(v):
        """``(form, extra cost)`` ways of reading value ``v`` in a parent combination."""
        if v in g.const:
            return [(_Lin(g.const[v]), 0)]
        opts = []
        if v in best:
            opts.append((best[v], 0))
            if deep[v] is not best[v]:
                opts.append((deep[v], 0))
        opts.append((_Lin.base(v), pending(v)))
        return opts

    def deep_of(v):
        if v in g.const:
            return _Lin(g.const[v])
        if v in deep and (g.uses[v] == 1 or deep[v].single() is not None):
            return deep[v]
        return _Lin.base(v)

    def cheapest(cands):
        out = None
        for c, form in cands:
            if out is None or c < out[0]:
                out = (c, form)
        return out[1]

    def node(k):
        op, a = g.op[k], g.args[k]
        form = dform = None
        if op in (ca.OP_ADD, ca.OP_SUB):
            sgn = 1.0 if op == ca.OP_ADD else -1.0
            dform = deep_of(a[0]).plus(deep_of(a[1]), sgn)
            cands = [(dform.cost(), dform)]
            for f0, e0 in options(a[0]):
                for f1, e1 in options(a[1]):
                    fm = f0.plus(f1, sgn)
                    cands.append((fm.cost() + e0 + e1, fm))
            form = cheapest(cands)
        elif op in (ca.OP_NEG, ca.OP_TWICE) or (
                op in (ca.OP_MUL, ca.OP_DIV) and a[1] in g.const and g.const[a[1]] != 0.0) or (
                op == ca.OP_MUL and a[0] in g.const):
            if op == ca.OP_NEG:
                c, v = -1.0, a[0]
            elif op == ca.OP_TWICE:
                c, v = 2.0, a[0]
            elif op == ca.OP_DIV:
                c, v = 1.0 / g.const[a[1]], a[0]
            elif a[0] in g.const:
                c, v = g.const[a[0]], a[1]
            else:
                c, v = g.const[a[1]], a[0]
            dform = deep_of(v).scaled(c)
            form = cheapest([(fm.scaled(c).cost() + e, fm.scaled(c)) for fm, e in options(v)])
        elif op == ca.OP_DIV and a[1] not in g.const:
            cands = []
            for fm, e in options(a[0]):
                if set(fm.groups) <= {None}:
                    terms = dict(fm.groups.get(None, {}))
                    if fm.c0 != 0.0:
                        terms[_Lin.ONE] = fm.c0
                    grouped = _Lin(0.0, {a[1]: terms})
                    cands.append((grouped.cost() + e, grouped))
            form = dform = cheapest(cands)
        elif op in (ca.OP_MUL, ca.OP_SQ) and not any(v in g.const for v in a):
            # constants out of products: (c x) y -> c (x y), sq(c x) -> c^2 sq(x)
            parts = []
            for v in a:
                p = None
                for fm in ((best[v], deep[v]) if v in best else ()):
                    s = fm.single()
                    if s is not None and s[0] != 1.0:
                        p = s
                        break
                parts.append(p)
            if any(p is not None for p in parts):
                coef, keys = 1.0, []
                for v, p in zip(a, parts):
                    keys.append(v if p is None else p[1])
                    coef *= 1.0 if p is None else p[0]
                if op == ca.OP_SQ:
                    coef *= coef
                plain = 1 + sum(pending(v) for v in a)
                pulled = 1 + (abs(coef) != 1.0) + sum(pending(v) for v, p in zip(a, parts)
                                                      if p is None)
                if pulled <= plain:
                    key = ("p", next(synthetic))
                    sx[key] = _Graph.apply(op, [get(b) for b in keys])
                    form = dform = _Lin(0.0, {None: {key: coef}})
        if form is not None:
            best[k], deep[k] = form, (dform if dform is not None else form)
            if g.uses[k] != 1:
                get(k)
            return None
        return _Graph.apply(op, [get(v) for v in a])

    return g.rebuild(ins, sx, None, node, read=get)


def _reassociate_products(g: _Graph, ins) -> list:
    """Outputs of ``g`` with product chains flattened and shared factors multiplied first."""
    ca = _casadi()
    prod = {}
    for k, op in enumerate(g.op):
        if op != ca.OP_MUL:
            continue
        coef, factors = 1.0, []
        for v in g.args[k]:
            if v in g.const:
                coef *= g.const[v]
            elif v in prod and g.uses[v] == 1:
                coef *= prod[v][0]
                factors += prod[v][1]
            else:
                factors.append(v)
        prod[k] = (coef, factors)
    roots = [k for k in prod if not (g.uses[k] == 1 and g.op[g.users[k][0]] == ca.OP_MUL)]
    count, with_coef = {}, {}
    for k in roots:
        for v in set(prod[k][1]):
            count[v] = count.get(v, 0) + 1
            with_coef[(prod[k][0], v)] = with_coef.get((prod[k][0], v), 0) + 1
    root_set = set(roots)
    sx = {}

    def product(k):
        if k not in root_set:
            return None                     # part of the chain of its single user
        coef, factors = prod[k]
        order = sorted(factors, key=lambda v: (-count.get(v, 0), v))
        # the constant goes with the most shared factor if other products share both,
        # else in front of the first factor of this product alone
        e, placed = None, coef == 1.0
        if not placed and order and with_coef.get((coef, order[0]), 0) >= 2:
            e, placed = coef * sx[order[0]], True
            order = order[1:]
        for v in order:
            if not placed and count.get(v, 0) <= 1:
                e = ca.SX(coef) if e is None else coef * e
                placed = True
            e = sx[v] if e is None else e * sx[v]
        if not placed:
            e = ca.SX(coef) if e is None else coef * e
        return e

    return g.rebuild(ins, sx, prod, product)


_POLY_TERMS = 32   # largest sum of products expanded by _factor_sums


def _factor_sums(g: _Graph, ins) -> list:
    """Outputs of ``g`` with sums of products expanded and refactored (greedy Horner).

    A node built from single-use sums, differences, scalings and products is written as a
    polynomial ``{factors: coef}`` in the values it reads (at most :data:`_POLY_TERMS` terms;
    larger ones stay as they are), and rebuilt by taking out the factor shared by most terms,
    recursively; every sub-polynomial is scaled to a leading coefficient 1 and built once, so
    that equal sub-sums of different outputs (``x_i * Q`` for ten entries ``i``) share ``Q``.
    """
    ca = _casadi()
    linear = {ca.OP_ADD: 1.0, ca.OP_SUB: -1.0}

    def mul(p, q):
        out = {}
        for f1, c1 in p.items():
            for f2, c2 in q.items():
                f = tuple(sorted(f1 + f2))
                out[f] = out.get(f, 0.0) + c1 * c2
        return {f: c for f, c in out.items() if c != 0.0}

    def add(p, q, sign):
        out = dict(p)
        for f, c in q.items():
            out[f] = out.get(f, 0.0) + sign * c
        return {f: c for f, c in out.items() if c != 0.0}

    poly, absorbed = {}, set()
    for k, op in enumerate(g.op):
        a, used = g.args[k], []

        def read(v, used=used):
            if v in g.const:
                return {(): g.const[v]}
            if v in poly and g.uses[v] == 1:
                used.append(v)
                return poly[v]
            return {(v,): 1.0}

        def plain(v):
            return {(): g.const[v]} if v in g.const else {(v,): 1.0}

        if op in linear:
            p = add(read(a[0]), read(a[1]), linear[op])
        elif op in (ca.OP_NEG, ca.OP_TWICE):
            c = -1.0 if op == ca.OP_NEG else 2.0
            p = {t: c * v for t, v in read(a[0]).items()}
        elif op == ca.OP_DIV and a[1] in g.const and g.const[a[1]] != 0.0:
            p = {t: v / g.const[a[1]] for t, v in read(a[0]).items()}
        elif op == ca.OP_MUL:
            p0, p1 = read(a[0]), read(a[1])
            if len(p0) * len(p1) > _POLY_TERMS:
                used.clear()
                p0, p1 = plain(a[0]), plain(a[1])
            p = mul(p0, p1)
        elif op == ca.OP_SQ:
            p0 = read(a[0])
            if len(p0) != 1:
                used.clear()
                p0 = plain(a[0])
            p = mul(p0, p0)
        else:
            continue
        if len(p) <= _POLY_TERMS:
            poly[k] = p
            absorbed.update(used)

    sx, memo = {}, {}

    def monomial(factors):
        e = None
        for v in factors:
            e = sx[v] if e is None else e * sx[v]
        return e

    def build(p):
        if not p:
            return ca.SX(0.0)
        items = sorted(p.items())
        lead = items[0][1]
        key = tuple((t, c / lead) for t, c in items)
        if key not in memo:
            memo[key] = build_monic({t: c for t, c in key})
        e = memo[key]
        return e if lead == 1.0 else (-e if lead == -1.0 else lead * e)

    def build_monic(q):
        count = {}
        for t in q:
            for v in set(t):
                count[v] = count.get(v, 0) + 1
        best = None
        for v, c in sorted(count.items()):
            if c >= 2 and (best is None or c > best[1]):
                best = (v, c)
        if best is None:
            e = None
            for t, c in sorted(q.items(), key=lambda it: (it[1] < 0, it[0])):
                term = ca.SX(c) if not t else (monomial(t) if abs(c) == 1.0
                                               else c * monomial(t))
                if e is None:
                    e = -term if c == -1.0 and t else term
                else:
                    e = e - term if c == -1.0 and t else e + term
            return e
        inside, rest = {}, {}
        for t, c in q.items():
            if best[0] in t:
                rem = list(t)
                rem.remove(best[0])
                inside[tuple(rem)] = c
            else:
                rest[t] = c
        e = sx[best[0]] * build(inside)
        return e + build(rest) if rest else e

    return g.rebuild(ins, sx, poly, lambda k: None if k in absorbed else build(poly[k]))


def _function_like(f, outs, name):
    """A CSE'd SX function with the inputs and I/O names of ``f`` and outputs ``outs``."""
    ca = _casadi()
    with casadi_simplification(False):                  # keep the shared reciprocals
        return ca.Function(name, f.sx_in(), outs, f.name_in(), f.name_out(), {"cse": True})


def fewer_operations(f, *, name: str | None = None):
    """An SX function that computes the same outputs with fewer operations.

    The generated C code of an SX function is one statement per instruction of its expression
    graph, so the graph is rewritten before generation (CasADi's ``cse`` only merges *identical*
    subexpressions; a graph built from a symbolic model with numeric parameters substituted is
    full of chains such as ``0.15*x + 0.50625*x + 0.03375*x`` that ``cse`` cannot see).
    Three rewrites, each a pure function of the instruction list (deterministic):

    1. **Linear combinations** (sums, differences, negations, scalings and divisions by
       constants) are collected per subexpression: ``c1*x + c2*x -> (c1 + c2)*x``, constants
       summed, ``a/d + b/d -> (a + b)/d``, constants taken out of products ``(c*x)*y ->
       c*(x*y)``.  A node is rewritten only where a small cost model (operations of the
       combination plus those of the subexpressions it absorbs) does not grow; a subexpression
       used more than once is kept as it is and shared.
    2. **Products** whose intermediate results are used once are flattened, and their factors
       multiplied in the order "shared by most products first", so that the common sub-products
       are computed once (e.g. ``c*sigma_i*r*e`` for ten entries ``i`` -> one ``c*r*e``).
    3. **Sums of products** are expanded (up to 32 terms) and refactored by taking out the
       factor shared by most terms, recursively (greedy Horner); each sub-sum is scaled to a
       leading coefficient 1 and built once, so ``x_i * Q`` for ten outputs ``i`` share ``Q``.

    Pass 1 runs after each of the others (they move constants next to each other), a
    denominator divided by more than once becomes one reciprocal ``1/d`` and multiplications,
    and a group of passes is kept only if the instruction count does not grow.

    The result has the inputs, outputs, I/O names and sparsity of ``f`` and is built with
    ``cse``.  Its values equal those of ``f`` **to rounding, not bitwise** (sums and products
    are formed in a different order, ``x/c`` becomes ``x*(1/c)``, ``a*b + a*c`` becomes
    ``a*(b + c)``): both are double-precision evaluations of the same expression, with rounding
    errors of the same size (for the WMR controller step both are within 1e-16 .. 3e-13 of a
    40-digit evaluation; a badly conditioned graph has large rounding errors in either form).  A
    term whose coefficients cancel exactly is dropped, so an infinite input can give ``0`` where
    ``f`` gives ``NaN``.  The C code generated from the result reproduces the result itself (not
    ``f``) to rounding, as for any function.

    Parameters
    ----------
    f : casadi.Function
        An SX function (``SXFunction``) without free variables.
    name : str, optional
        Name of the result (default: ``f.name()``).

    Returns
    -------
    casadi.Function
        SX function with ``n_instructions()`` at most that of ``f`` rebuilt with ``cse`` (that
        function itself if no rewrite helps).

    Notes
    -----
    CasADi simplifies ``x * (1/d)`` to ``x / d`` on the fly; the shared reciprocals are built
    inside :func:`casadi_simplification` ``(False)``, which restores the caller's setting on
    exit.  The switch is process-wide, so do not build CasADi expressions in another thread
    while this runs.
    """
    ca = _casadi()
    if not isinstance(f, ca.Function):
        raise WMRTypeError(f"f: expected a casadi.Function, found {type(f).__name__}")
    if not f.is_a("SXFunction"):
        raise WMRInputError(f"f: expected an SX function (SXFunction), found {f.class_name()} "
                            f"{f.name()!r}")
    if f.has_free():
        raise WMRInputError(f"f: expected no free variables, found {f.free_sx()}")
    if name is None:
        name = f.name()
    elif not isinstance(name, str) or not _IDENT.match(name):
        raise WMRInputError(f"name: expected a C identifier, found {name!r}")
    def fold(h):
        graph, counts = _Graph(h), {}
        _fold_linear(graph, h.sx_in(), divisions=counts)       # dry run: count divisions
        shared = frozenset(d for d, c in counts.items() if c > 1)
        return _function_like(f, _fold_linear(graph, h.sx_in(), reciprocal_of=shared), name)

    def reassociate(h):
        return _function_like(f, _reassociate_products(_Graph(h), h.sx_in()), name)

    def factor(h):
        return _function_like(f, _factor_sums(_Graph(h), h.sx_in()), name)

    # the passes are heuristics: a pass (with the folding after it) is kept only if the graph
    # does not grow, and the result is never longer than the graph given (with cse)
    ins = f.sx_in()
    out = ca.Function(name, ins, f.call(ins), f.name_in(), f.name_out(), {"cse": True})
    for passes in ((fold, reassociate, fold), (factor, fold), (reassociate, fold)):
        h = out
        for rewrite in passes:
            h = rewrite(h)
        if h.n_instructions() <= out.n_instructions():
            out = h
    return out

