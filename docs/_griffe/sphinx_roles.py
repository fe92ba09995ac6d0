"""A griffe extension for the API reference (mkdocs.yml loads it; it is not a page of the site).

wecjax's docstrings are Google style with Sphinx cross-reference roles (``:func:`simulate```,
``:class:`~wecjax.model.Compressible```). mkdocstrings renders Markdown, where a role would show
as literal text, so this extension rewrites each role, before the docstrings are parsed, into an
optional autorefs link: a link where the target has a reference page, plain code where it has
none (a private helper, another package's object), and never a warning. It also keeps a unit
in brackets after a bracketed interval (``[lo, hi] [m]``) from being read as a Markdown
reference link.
"""

from __future__ import annotations

import html
import re

import griffe

_ROLE = re.compile(r":(?:py:)?(func|class|meth|mod|attr|data|exc|obj):`(~?)([^`]+)`")
_BRACKETS = re.compile(r"\] \[")


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring of the package into optional autorefs links."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = _rewrite(obj.docstring.value, obj, pkg)

    def on_package_loaded(self, *, pkg: griffe.Module, **kwargs) -> None:
        """The same hook under its griffe 1 name (the rewrite is idempotent, should both run)."""
        self.on_package(pkg=pkg)


def _walk(obj):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


def _lookup(path: str, pkg: griffe.Module) -> str | None:
    """The canonical path of ``path`` inside the package, or None where it is not there."""
    if path == pkg.path:
        return path
    if not path.startswith(pkg.path + "."):
        return None
    try:
        found = pkg[path[len(pkg.path) + 1 :]]
    except (KeyError, ValueError):
        return None
    if found.is_alias:
        try:
            target = found.target_path
        except Exception:  # noqa: BLE001 (an alias to another package: no page here)
            return None
        return target if target.startswith(pkg.path + ".") or target == pkg.path else None
    return found.path


def _resolve(name: str, obj: griffe.Object, pkg: griffe.Module) -> str | None:
    name = name.lstrip(".")
    scopes = []
    scope = obj if (obj.is_module or obj.is_class) else obj.parent
    while scope is not None:
        scopes.append(scope.path)
        scope = scope.parent
    for candidate in [name, *(f"{s}.{name}" for s in scopes)]:
        if (path := _lookup(candidate, pkg)) is not None:
            return path
    return None


def _rewrite(text: str, obj: griffe.Object, pkg: griffe.Module) -> str:
    def role(match: re.Match) -> str:
        _, short, target = match.groups()
        target = target.strip()
        title = target.rsplit(".", 1)[-1] if short else target
        path = _resolve(target, obj, pkg)
        code = f"<code>{html.escape(title)}</code>"
        if path is None:
            return code
        return f'<autoref identifier="{html.escape(path)}" optional>{code}</autoref>'

    return _BRACKETS.sub("] \\[", _ROLE.sub(role, text))
