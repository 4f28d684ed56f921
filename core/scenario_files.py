"""Checks that the files a scenario names exist: its model directives and, with perception
"surrogate", the surrogate's statistics (part of ``validate_scenario``).

``package://barrierless/...`` URLs are resolved with Drake's PackageMap from the models folder's
``package.xml``, as the cell's parser resolves them (models/__init__.py ``add_package_paths``);
the models package itself is a layer up and is not imported here.
"""

import functools
import pathlib
import re

from pydrake.multibody.parsing import LoadModelDirectives, PackageMap

from barrierless.scenario import Scenario, ScenarioError
from barrierless.scenario_checks import MODELS_DIR

PACKAGE_NAME = "barrierless"  # the name in models/package.xml
_URL_SCHEME = re.compile(r"[A-Za-z][A-Za-z0-9+.-]*://")


@functools.cache
def _package_map() -> PackageMap:
    package_map = PackageMap()
    package_map.AddPackageXml(str(MODELS_DIR / "package.xml"))
    return package_map


def _resolve_ours(url: str, source: str, field: str) -> pathlib.Path:
    """The file of a ``package://barrierless/`` or ``file://`` URL, which must exist."""
    try:
        path = pathlib.Path(_package_map().ResolveUrl(url))
    except RuntimeError as e:  # Drake: "URI '...' resolved to '...' which does not exist."
        message = " ".join(str(e).split()).removeprefix("error: ")
        raise ScenarioError(source, field, url, f"no such file ({message})") from None
    if not path.is_file():
        raise ScenarioError(source, field, url, f"is not a file ({path})")
    return path


def _resolve_model_url(url: str, source: str, field: str) -> pathlib.Path | None:
    """The file of a model or directives URL that Drake's parser will read: a ``package://``
    or ``file://`` URL (it takes no plain path); ours and ``file://`` ones must exist and are
    returned, another package's must be known to the package map (None: Drake's own, fetched
    on demand, left to the parser)."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme not in ("package", "model", "file"):
        raise ScenarioError(
            source,
            field,
            url,
            "must be a package:// or file:// URL (e.g. package://barrierless/cell.dmd.yaml, "
            "file:///abs/path/cell.dmd.yaml)",
        )
    package = rest.partition("/")[0]
    if scheme == "file" or package == PACKAGE_NAME:
        return _resolve_ours(url, source, field)
    if not _package_map().Contains(package):
        known = ", ".join(sorted(_package_map().GetPackageNames()))
        raise ScenarioError(source, field, url, f"names an unknown package (known: {known})")
    return None


def _validate_directives_file(url: str, source: str) -> None:
    """``directives_file``: a URL (:func:`_resolve_model_url`) of a file of model directives
    whose own files exist (:func:`_check_directives`)."""
    path = _resolve_model_url(url, source, "directives_file")
    if path is not None:
        _check_directives(path, url, source)


def _check_directives(
    path: pathlib.Path,
    url: str,
    source: str,
    seen: frozenset = frozenset(),
    field: str = "directives_file",
) -> None:
    """The file reads as model directives (its YAML), and the model files it adds, and the
    directives files it includes, are URLs that resolve (:func:`_resolve_model_url`; included
    directives are checked in turn)."""
    try:
        directives = LoadModelDirectives(str(path))
    except RuntimeError as e:
        message = " ".join(str(e).split())[:300]
        raise ScenarioError(source, field, url, f"not model directives ({message})") from None
    seen = seen | {path.resolve()}
    for k, directive in enumerate(directives.directives):
        for kind in ("add_model", "add_directives"):
            entry = getattr(directive, kind)
            if entry is None:
                continue
            entry_field = f"directives[{k}].{kind}.file"
            target = _resolve_model_url(entry.file, str(path), entry_field)
            if kind == "add_directives" and target is not None and target.resolve() not in seen:
                _check_directives(target, entry.file, str(path), seen, entry_field)


def resolve_weights_path(path_or_url: str | pathlib.Path) -> pathlib.Path:
    """Maps ``package://barrierless/<file>`` to the models folder; other strings are paths
    (the detector's weights, the surrogate's statistics; ``barrierless.models`` re-exports it).

    ``file:///abs/path`` is the path ``/abs/path``.

    Raises:
        ValueError: A ``package://`` URL of another package, or a URL of another scheme.
    """
    text = str(path_or_url)
    if text.startswith("package://"):
        package, _, relative = text[len("package://") :].partition("/")
        if package != PACKAGE_NAME or not relative:
            raise ValueError(f"only package://{PACKAGE_NAME}/<file> URLs are known")
        return MODELS_DIR / relative
    if text.startswith("file://"):
        if not text.startswith("file:///"):
            raise ValueError("a file URL needs an absolute path (file:///abs/path)")
        return pathlib.Path(text[len("file://") :])
    if _URL_SCHEME.match(text):
        raise ValueError(
            f"only package://{PACKAGE_NAME}/<file> and file:/// URLs are known; nothing is "
            "downloaded (give a local path)"
        )
    return pathlib.Path(text)


def _validate_surrogate_file(path_or_url: str, source: str) -> None:
    """The surrogate's statistics: a ``package://barrierless/`` URL or a path, to a file (as
    ``SurrogateStatistics.load(resolve_weights_path(...))`` reads it when the cell is built)."""
    field = "perception_config.surrogate"
    try:
        path = resolve_weights_path(path_or_url)
    except ValueError as e:
        raise ScenarioError(source, field, path_or_url, str(e)) from None
    if not path.exists():
        raise ScenarioError(source, field, path_or_url, f"no such file ({path.absolute()})")
    if not path.is_file():
        raise ScenarioError(source, field, path_or_url, f"is not a file ({path.absolute()})")


def validate_scenario_files(s: Scenario, source: str) -> None:
    """The files the scenario names: ``directives_file``, and ``perception_config.surrogate``
    when ``perception`` is "surrogate".

    Raises:
        ScenarioError: a file that cannot be resolved or does not exist.
    """
    _validate_directives_file(s.directives_file, source)
    if s.perception == "surrogate":
        _validate_surrogate_file(s.perception_config.surrogate, source)
