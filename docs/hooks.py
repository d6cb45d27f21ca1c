"""mkdocs hooks: the parts of the site generated from the code (``hooks:`` in mkdocs.yml).

* ``<!-- settings-table -->`` in a page becomes the table of :class:`app.settings.Settings`: every field's
  environment variable, type, default, constraints and docstring, so the configuration reference cannot
  drift from the code.
* ``index.md`` is README.md with its ``docs/`` links made relative: the README is the one home page.
* ``reference/core.md`` and ``reference/app.md`` are generated: one mkdocstrings block per module found
  under ``core/`` and ``app/`` (migrations excepted), so a new module is documented without editing a page.
"""

from __future__ import annotations

import pkgutil
from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parent.parent
MARKER = "<!-- settings-table -->"
PACKAGES = {"core": "The numerics (`core/`)", "app": "The service (`app/`)"}
SKIP = (".migrations",)


def _constraints(info) -> str:
    out = []
    for m in info.metadata:
        for attr, sym in (
            ("gt", ">"),
            ("ge", "≥"),
            ("lt", "<"),
            ("le", "≤"),
            ("min_length", "len ≥"),
            ("max_length", "len ≤"),
        ):
            v = getattr(m, attr, None)
            if v is not None:
                out.append(f"{sym} {v}")
    return ", ".join(out)


def _type(annotation) -> str:
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "").replace("pathlib.", "")


def settings_table() -> str:
    """The Markdown table of every :class:`app.settings.Settings` field."""
    from app.settings import Settings

    prefix = Settings.model_config.get("env_prefix", "")
    rows = ["| Variable | Meaning | Type | Default | Constraints |", "|---|---|---|---|---|"]
    for name, info in Settings.model_fields.items():
        if not info.description:
            raise ValueError(f"app.settings.Settings.{name} has no docstring: document it under the field")
        env = info.validation_alias if isinstance(info.validation_alias, str) else f"{prefix}{name}".upper()
        value = str(info.default).lower() if isinstance(info.default, bool) else info.default
        default = "" if info.default is None else f"`{value}`"
        meaning = " ".join(info.description.split()).replace("|", "\\|")
        rows.append(f"| `{env}` | {meaning} | `{_type(info.annotation)}` | {default} | {_constraints(info)} |")
    return "\n".join(rows)


def _modules(package: str) -> list[str]:
    mod = __import__(package)
    names = [package]
    for info in pkgutil.walk_packages(mod.__path__, prefix=f"{package}."):
        if not any(s in info.name for s in SKIP):
            names.append(info.name)
    return sorted(names)


def reference_page(package: str) -> str:
    lines = [f"# {PACKAGES[package]}", "", "Generated from the docstrings (mkdocstrings); one section per module.", ""]
    for name in _modules(package):
        lines += [
            f"## `{name}`",
            "",
            f"::: {name}",
            "    options:",
            "      show_root_heading: false",
            "      heading_level: 3",
            "",
        ]
    return "\n".join(lines)


def on_files(files, config):
    readme = (ROOT / "README.md").read_text(encoding="utf-8").replace("](docs/", "](")
    files.append(File.generated(config, "index.md", content=readme))
    for package in PACKAGES:
        files.append(File.generated(config, f"reference/{package}.md", content=reference_page(package)))
    return files


def on_page_markdown(markdown, page, config, files):
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, settings_table())
    return markdown
