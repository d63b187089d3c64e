"""Griffe extension for the API reference: Sphinx cross-reference roles as mkdocs-autorefs links.

The docstrings are Sphinx style (``:param x:``, ``:class:`RLPolicy```). mkdocstrings parses the
fields; this extension turns the roles (``:class:``, ``:func:``, ``:meth:``, ``:attr:``,
``:data:``, ``:mod:``, ``:exc:``, ``:obj:``) into *optional* autorefs: a link where the target
is documented on some page, plain code where it is not (e.g. ``stable_baselines3.PPO``), so an
outside name is never a broken link or a build warning. A relative target (``:meth:`reset```)
is looked up in the scope of the docstring's class or module.
"""

from __future__ import annotations

import html
import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|data|mod|exc|obj|const):`(?P<target>[^`]+)`")
_PACKAGES = ("rmpc_env", "controllers", "benchmarks")


def _scope(obj: griffe.Object) -> str:
    """The path a relative target is resolved in: the object itself if it is a module or class, else its parent."""
    if obj.is_module or obj.is_class or obj.parent is None:
        return obj.path
    return obj.parent.path


def _link(match: re.Match[str], scope: str) -> str:
    target = match.group("target").strip()
    if "<" in target and target.endswith(">"):  # :class:`title <target>`
        title, _, target = target[:-1].partition("<")
        title = title.strip()
    else:
        short = target.startswith("~")
        target = target.lstrip("~.")
        title = target.rsplit(".", 1)[-1] if short else target
    target = target.lstrip("~.")
    identifier = target if target.split(".", 1)[0] in _PACKAGES else f"{scope}.{target}"
    return f'<autoref identifier="{html.escape(identifier)}" optional><code>{html.escape(title)}</code></autoref>'


class SphinxRoles(griffe.Extension):
    """Rewrite the Sphinx roles of every docstring into optional autorefs before it is parsed."""

    def on_instance(self, *, node: Any, obj: griffe.Object, agent: Any, **kwargs: Any) -> None:
        if obj.docstring is None or ":`" not in obj.docstring.value:
            return
        scope = _scope(obj)
        obj.docstring.value = _ROLE.sub(lambda match: _link(match, scope), obj.docstring.value)
