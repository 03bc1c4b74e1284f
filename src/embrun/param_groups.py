"""Kernel parameters declared once, as named groups, and flattened into plain parameters.

A Warp struct would name a group of kernel parameters once, but on the CPU Warp
specialises only contiguous *top-level* array parameters to constant strides, not
arrays inside a struct: the list loops are slower through a struct and round
differently. A :class:`ParamGroup` keeps the parameters top-level and still declares
them in one place::

    class NeighbourLists(ParamGroup):
        count: wp.array(dtype=wp.int32)
        index: wp.array(dtype=wp.int32)
        cap: int

    @wp.kernel
    @flatten_groups
    def k(start: int, lists: NeighbourLists, out: wp.array(dtype=float)):
        i = wp.tid() + start
        out[i] = float(lists.count[i]) + helper(lists, i)

:func:`flatten_groups` rewrites the function before Warp reads it: the group parameter
becomes one plain parameter per field (``lists_count``, ``lists_index``, ``lists_cap``,
in the declared order), ``lists.count`` becomes ``lists_count``, and ``lists`` passed as
a call argument becomes its fields in order (so a ``@wp.func`` declared with the same
group takes it whole). Groups may hold groups. The launch passes the fields' values
in the same order: :meth:`ParamGroup.pack`.

How: Warp reads a function's parameters from its signature and annotations and its body
from the source lines that ``linecache`` holds for its code object; the rewritten
function is compiled from generated source registered in ``linecache`` under a name
that says which function it came from, with the annotations set from the group fields'
types.
"""

from __future__ import annotations

import ast
import inspect
import linecache
import textwrap
from typing import Any


class ParamGroup:
    """A named list of kernel parameters: subclass it and annotate the fields (Warp types,
    or other groups). An instance holds one value per field (all given by keyword) and
    launches with :meth:`args`."""

    def __init__(self, **values: Any) -> None:
        self._check(values)
        for name, value in values.items():
            setattr(self, name, value)

    def args(self) -> list[Any]:
        """This instance's launch arguments, in field order."""
        return type(self).pack(**{name: getattr(self, name) for name in self.fields()})

    def __repr__(self) -> str:
        inner = ", ".join(f"{name}={getattr(self, name)!r}" for name in self.fields())
        return f"{type(self).__name__}({inner})"

    @classmethod
    def fields(cls) -> dict[str, Any]:
        """Field name -> Warp type (or ParamGroup subclass), in declaration order. Read from the
        annotations once per class (launches pack groups every call: no re-evaluation there)."""
        cached = cls.__dict__.get("_fields_cache")
        if cached is None:
            cached = {}
            for klass in reversed(cls.__mro__):
                if klass in (ParamGroup, object):
                    continue
                cached.update(inspect.get_annotations(klass, eval_str=True))
            cls._fields_cache = cached
        return cached

    @classmethod
    def flat(cls, prefix: str) -> list[tuple[str, Any]]:
        """(parameter name, Warp type) of every leaf field, nested groups expanded."""
        out: list[tuple[str, Any]] = []
        for name, typ in cls.fields().items():
            if _is_group(typ):
                out.extend(typ.flat(f"{prefix}_{name}"))
            else:
                out.append((f"{prefix}_{name}", typ))
        return out

    @classmethod
    def pack(cls, **values: Any) -> list[Any]:
        """The launch arguments of the group, in field order; a nested group's value is its
        own packed list or an instance. Every field must be given."""
        fields = cls._check(values)
        out: list[Any] = []
        for name, typ in fields.items():
            value = values[name]
            if _is_group(typ):
                out.extend(value.args() if isinstance(value, ParamGroup) else value)
            else:
                out.append(value)
        return out

    @classmethod
    def _check(cls, values: dict[str, Any]) -> dict[str, Any]:
        fields = cls.fields()
        unknown = set(values) - set(fields)
        missing = [name for name in fields if name not in values]
        if unknown or missing:
            raise TypeError(f"{cls.__name__}: missing {missing or 'none'}, unknown {sorted(unknown) or 'none'}")
        return fields


def _is_group(typ: Any) -> bool:
    return isinstance(typ, type) and issubclass(typ, ParamGroup)


class _Flatten(ast.NodeTransformer):
    """Rewrites uses of group parameters: ``g.a.b`` -> ``g_a_b``; ``g`` (or ``g.a`` naming a
    nested group) as a call argument -> its leaf parameters."""

    def __init__(self, groups: dict[str, type[ParamGroup]]) -> None:
        self.groups = groups

    def _path(self, node: ast.AST) -> list[str] | None:
        parts: list[str] = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        if isinstance(node, ast.Name) and node.id in self.groups:
            return [node.id, *reversed(parts)]
        return None

    def _resolve(self, path: list[str]) -> tuple[Any, int]:
        """The type that ``path`` names and how many of its parts name groups."""
        typ: Any = self.groups[path[0]]
        depth = 1
        for part in path[1:]:
            if not _is_group(typ):
                break
            fields = typ.fields()
            if part not in fields:
                raise AttributeError(f"parameter group {typ.__name__} has no field '{part}'")
            typ = fields[part]
            depth += 1
        return typ, depth

    def visit_Attribute(self, node: ast.Attribute) -> ast.AST:
        path = self._path(node)
        if path is None:
            return self.generic_visit(node)
        typ, depth = self._resolve(path)
        if _is_group(typ):
            return node  # a whole group outside a call argument: left for Warp to refuse
        name = ast.Name(id="_".join(path[:depth]), ctx=node.ctx)
        rest: ast.AST = name
        for part in path[depth:]:  # attribute of a field (e.g. a struct's member)
            rest = ast.Attribute(value=rest, attr=part, ctx=node.ctx)
        return ast.copy_location(rest, node)

    def visit_Call(self, node: ast.Call) -> ast.AST:
        self.generic_visit(node)
        args: list[ast.expr] = []
        for arg in node.args:
            path = self._path(arg) if isinstance(arg, ast.Name | ast.Attribute) else None
            if isinstance(arg, ast.Name) and arg.id in self.groups:
                path = [arg.id]
            if path is not None:
                typ, depth = self._resolve(path)
                if _is_group(typ) and depth == len(path):
                    prefix = "_".join(path)
                    args.extend(ast.Name(id=name, ctx=ast.Load()) for name, _ in typ.flat(prefix))
                    continue
            args.append(arg)
        node.args = args
        return node


def flatten_groups(func: Any) -> Any:
    """The function with its :class:`ParamGroup` parameters flattened (see the module
    docstring); apply it below ``@wp.kernel`` / ``@wp.func``."""
    annotations = inspect.get_annotations(func, eval_str=True)
    groups = {name: typ for name, typ in annotations.items() if _is_group(typ)}
    if not groups:
        return func
    tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    fn = tree.body[0]
    fn.decorator_list = []
    flat: dict[str, Any] = {}
    for name, typ in annotations.items():
        if name == "return":
            continue
        if name in groups:
            flat.update(typ.flat(name))
        else:
            flat[name] = typ
    fn.args = ast.arguments(posonlyargs=[], args=[ast.arg(arg=name) for name in flat], vararg=None,
                            kwonlyargs=[], kw_defaults=[], kwarg=None, defaults=[])
    fn.returns = None
    fn.body = [_Flatten(groups).visit(stmt) for stmt in fn.body]
    source = ast.unparse(ast.fix_missing_locations(tree)) + "\n"
    filename = f"<flatten_groups {func.__module__}.{func.__qualname__}>"
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    namespace: dict[str, Any] = {}
    exec(compile(source, filename, "exec"), func.__globals__, namespace)  # noqa: S102 - our own source
    out = namespace[fn.name]
    if "return" in annotations:
        flat["return"] = annotations["return"]
    out.__annotations__ = flat
    out.__qualname__ = func.__qualname__
    out.__doc__ = func.__doc__
    return out
