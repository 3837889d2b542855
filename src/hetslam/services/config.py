"""Service configuration in three layers: a YAML file, overridden by HETSLAM_<SERVICE>_<FIELD>
environment variables, overridden by CLI flags. Each service has a pydantic model; a wrong
field name or type in any layer is reported with where it came from."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, get_args, get_origin

import yaml
from pydantic import BaseModel, ValidationError

from hetslam.transport.errors import ServiceConfigError


def _is_list(annotation) -> bool:
    return get_origin(annotation) in (list, tuple) or any(get_origin(a) in (list, tuple) for a in get_args(annotation))


def env_overrides(model: type[BaseModel], prefix: str, environ: Mapping[str, str]) -> dict[str, Any]:
    """HETSLAM_WORKER_CONCURRENCY=2 -> {"concurrency": "2"}; lists are comma-separated."""
    out: dict[str, Any] = {}
    fields = model.model_fields
    for name, value in environ.items():
        if not name.startswith(prefix):
            continue
        field = name[len(prefix) :].lower()
        if field not in fields:
            known = ", ".join(prefix + f.upper() for f in fields)
            raise ServiceConfigError(f"environment variable {name} is not a setting (known: {known})")
        if _is_list(fields[field].annotation):
            out[field] = [v.strip() for v in value.split(",") if v.strip()]
        else:
            out[field] = value
    return out


def load_config(
    model: type[BaseModel],
    yaml_path: str | os.PathLike | None,
    env_prefix: str,
    cli: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
):
    """-> model instance; YAML < environment < CLI (CLI values of None mean 'not given')."""
    data: dict[str, Any] = {}
    source = "defaults"
    if yaml_path:
        path = Path(yaml_path)
        try:
            loaded = yaml.safe_load(path.read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ServiceConfigError(f"config {path}: cannot read ({exc})") from None
        if not isinstance(loaded, dict):
            raise ServiceConfigError(f"config {path}: expected a mapping of settings, got {type(loaded).__name__}")
        data.update(loaded)
        source = str(path)
    env = env_overrides(model, env_prefix, os.environ if environ is None else environ)
    data.update(env)
    data.update({k: v for k, v in (cli or {}).items() if v is not None})
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            field = ".".join(str(p) for p in err["loc"])
            where = "CLI" if cli and err["loc"] and cli.get(err["loc"][0]) is not None else (
                f"environment {env_prefix}{str(err['loc'][0]).upper()}" if err["loc"] and err["loc"][0] in env else source
            )  # fmt: skip
            problems.append(f"{field}: {err['msg']} (from {where})")
        raise ServiceConfigError(f"{model.__name__}: " + "; ".join(problems)) from None
