"""The one jinja2 environment of the report templates (``<package>/templates/*.j2``).

Reports are templates filled with computed values: the words are in the
template, every number and verdict comes from the caller's context, so a
sentence cannot contradict the table next to it. ``*.html.j2`` templates are
autoescaped; undefined names are errors.
"""

from __future__ import annotations

import functools
from typing import Any

__all__ = ["render"]


@functools.cache
def _environment(package: str):
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader(package, "templates"),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html.j2",),
                                            default_for_string=False),
        trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined)


def render(package: str, template: str, **context: Any) -> str:
    """Render ``template`` of ``package``'s ``templates`` folder with ``context``."""
    return _environment(package).get_template(template).render(**context)
