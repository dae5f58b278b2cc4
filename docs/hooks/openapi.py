"""MkDocs hook: the HTTP API page, rendered from the job server's own OpenAPI schema.

At build time the hook builds the app (`dexdash.api.app.create_app`; nothing runs, the
lifespan is not entered), takes `app.openapi()`, writes it into the site as
`reference/openapi.json` and replaces the `<!-- openapi -->` marker of
`reference/http-api.md` with one section per endpoint and one table per schema. So the page
always says what the server of this commit serves. Plain Markdown, no JavaScript: the page
reads offline like the rest of the site.
"""

from __future__ import annotations

import json
import re
import tempfile
from pathlib import Path
from typing import Any

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.structure.files import File, Files
from mkdocs.structure.pages import Page

MARKER = "<!-- openapi -->"
PAGE = "reference/http-api.md"
SCHEMA_FILE = "reference/openapi.json"
METHODS = ("get", "post", "put", "patch", "delete")

_schema: dict[str, Any] = {}


def openapi_schema() -> dict[str, Any]:
    """The OpenAPI schema of the app `dexdash serve` runs, with default settings."""
    from dexdash.api.app import create_app
    from dexdash.api.settings import Settings

    with tempfile.TemporaryDirectory() as runs_dir:
        settings = Settings(
            host="127.0.0.1", runs_dir=Path(runs_dir), backend="local", ray_address=None
        )
        return create_app(settings).openapi()


def on_files(files: Files, config: MkDocsConfig) -> Files:
    _schema.clear()
    _schema.update(openapi_schema())
    content = json.dumps(_schema, indent=2, sort_keys=True) + "\n"
    files.append(File.generated(config, SCHEMA_FILE, content=content))
    return files


def on_page_markdown(markdown: str, page: Page, config: MkDocsConfig, files: Files) -> str:
    if page.file.src_uri != PAGE:
        return markdown
    if MARKER not in markdown:
        raise ValueError(f"{PAGE} has no {MARKER} marker for the rendered schema")
    return markdown.replace(MARKER, render(_schema))


def _anchor(name: str) -> str:
    return "schema-" + re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def _prose(text: str) -> str:
    """`text` with `<` and `>` outside code spans escaped, so that `replay:<file>` shows as
    written instead of reading as an HTML tag."""
    parts = re.split(r"(`[^`]*`)", text)
    return "".join(
        part if part.startswith("`") else part.replace("<", "&lt;").replace(">", "&gt;")
        for part in parts
    )


def _cell(text: object) -> str:
    return _prose(str(text)).replace("|", "\\|").replace("\n", " ").strip()


def _describe(spec: dict[str, Any], schema: dict[str, Any]) -> str:
    """A table cell: the description, then the limits and the default."""
    variants = [schema, *schema.get("anyOf", ())]
    parts = [_cell(spec.get("description", "")), *(_limits(s) for s in variants)]
    return "; ".join(x for x in parts if x)


def _type(schema: dict[str, Any]) -> str:
    """A schema's type in a few words, with links to the named schemas."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return f"[`{name}`](#{_anchor(name)})"
    for key in ("anyOf", "oneOf", "allOf"):
        if key in schema:
            return " or ".join(_type(s) for s in schema[key])
    kind = schema.get("type")
    if kind == "array":
        return f"array of {_type(schema.get('items', {}))}"
    if kind == "object" and "additionalProperties" in schema:
        extra = schema["additionalProperties"]
        return "object" if extra is True else f"object of {_type(extra)}"
    if "enum" in schema:
        return " \\| ".join(f"`{json.dumps(v)}`" for v in schema["enum"])
    if "const" in schema:
        return f"`{json.dumps(schema['const'])}`"
    if kind is None:
        return "any"
    text = f"`{kind}`"
    if "format" in schema:
        text += f" ({schema['format']})"
    return text


def _limits(schema: dict[str, Any]) -> str:
    words = {
        "minimum": ">=",
        "exclusiveMinimum": ">",
        "maximum": "<=",
        "exclusiveMaximum": "<",
        "minLength": "length >=",
        "maxLength": "length <=",
        "minItems": "items >=",
        "maxItems": "items <=",
        "pattern": "pattern",
    }
    parts = [f"{word} `{schema[key]}`" for key, word in words.items() if key in schema]
    if "default" in schema:
        parts.append(f"default `{json.dumps(schema['default'])}`")
    return ", ".join(parts)


def _parameters(operation: dict[str, Any]) -> list[str]:
    params = operation.get("parameters", [])
    if not params:
        return []
    out = ["| parameter | in | type | required | description |", "| --- | --- | --- | --- | --- |"]
    for p in params:
        schema = p.get("schema", {})
        required = "yes" if p.get("required") else "no"
        out.append(
            f"| `{p['name']}` | {p['in']} | {_type(schema)} | {required} | {_describe(p, schema)} |"
        )
    return [*out, ""]


def _body(operation: dict[str, Any]) -> list[str]:
    body = operation.get("requestBody")
    if not body:
        return []
    kinds = ", ".join(
        f"`{media}`: {_type(spec.get('schema', {}))}"
        for media, spec in body.get("content", {}).items()
    )
    required = " (required)" if body.get("required") else ""
    return [f"Request body{required}: {kinds}", ""]


def _responses(operation: dict[str, Any]) -> list[str]:
    out = ["| status | description | body |", "| --- | --- | --- |"]
    for code, response in operation.get("responses", {}).items():
        content = response.get("content", {})
        body = ", ".join(
            f"`{media}`: {_type(spec.get('schema', {}))}" for media, spec in content.items()
        )
        out.append(f"| {code} | {_cell(response.get('description', ''))} | {body} |")
    return [*out, ""]


def _schema_table(name: str, schema: dict[str, Any]) -> list[str]:
    out = [f"### `{name}` {{#{_anchor(name)}}}", ""]
    if schema.get("description"):
        out += [_prose(schema["description"].strip()), ""]
    properties = schema.get("properties")
    if not properties:
        out += [f"Type: {_type(schema)}", ""]
        return out
    required = set(schema.get("required", ()))
    out += ["| field | type | required | description |", "| --- | --- | --- | --- |"]
    for field, spec in properties.items():
        req = "yes" if field in required else "no"
        out.append(f"| `{field}` | {_type(spec)} | {req} | {_describe(spec, spec)} |")
    if schema.get("additionalProperties") is False:
        out += ["", "Other fields are refused (422)."]
    return [*out, ""]


def render(schema: dict[str, Any]) -> str:
    """The endpoints and schemas of `schema` as Markdown."""
    out: list[str] = [
        f"OpenAPI {schema.get('openapi', '')}, {schema['info']['title']} "
        f"{schema['info'].get('version', '')}; the schema itself: "
        f"[`openapi.json`](openapi.json).",
        "",
        "## Endpoints",
        "",
    ]
    for path, item in schema["paths"].items():
        for method in METHODS:
            operation = item.get(method)
            if operation is None:
                continue
            out += [f"### `{method.upper()} {path}`", ""]
            if operation.get("summary"):
                out += [f"**{_prose(operation['summary'])}**", ""]
            if operation.get("description"):
                out += [_prose(operation["description"].strip()), ""]
            out += _parameters(operation) + _body(operation) + _responses(operation)
    out += ["## Schemas", ""]
    for name, spec in sorted(schema.get("components", {}).get("schemas", {}).items()):
        out += _schema_table(name, spec)
    return "\n".join(out)
