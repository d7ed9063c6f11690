"""User mistakes end a command with one clear line and exit code 2, never a traceback.

A wrong path, a file that is not what it should be, an unknown experiment or a misspelt config
key are the user's to fix, so the commands (``semdrive <stage>``, ``src/train.py``,
``src/evaluate.py``) report them as one line; programming errors keep their traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from hydra.errors import HydraException, MissingConfigException
from omegaconf import DictConfig
from omegaconf.errors import OmegaConfBaseException

USER_ERRORS: tuple[type[BaseException], ...] = (
    FileNotFoundError,
    NotADirectoryError,
    ValueError,
    HydraException,
    OmegaConfBaseException,
)
EXIT_USER_ERROR = 2
# lines of Hydra's and OmegaConf's messages that are detail, not the message
_DETAIL_PREFIXES = ("full_key:", "object_type", "reference_type", "Search path", "provider=")
log = logging.getLogger("semdrive")


def one_line(error: BaseException) -> str:
    """The message of ``error`` on one line (Hydra's lists of options folded in)."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    kept: list[str] = []
    for line in lines:
        if line.startswith(_DETAIL_PREFIXES) or line.startswith("Available options"):
            break
        kept.append(line)
    text = " ".join(kept) or type(error).__name__
    options = getattr(error, "options", None) if isinstance(error, MissingConfigException) else None
    if options:
        text += f" (available: {', '.join(sorted(options))})"
    return text


@contextmanager
def reported_as_one_line() -> Iterator[None]:
    """Turn a user mistake raised inside into one logged line and ``SystemExit(2)``."""
    try:
        yield
    except USER_ERRORS as error:
        log.error("%s", one_line(error))
        raise SystemExit(EXIT_USER_ERROR) from None


def one_handler_per_record(
    names: Sequence[str] = ("lightning", "lightning.pytorch", "mlflow"),
) -> None:
    """Libraries that add their own stream handler at import (``lightning`` always, Lightning's
    trainer and MLflow when imported before logging was configured) print every record twice
    once the command's root handler exists: let them use the root's handler only. Called where
    a Trainer is made, after the import."""
    if not logging.getLogger().handlers:
        return
    for name in names:
        library = logging.getLogger(name)
        for handler in list(library.handlers):
            if isinstance(handler, logging.StreamHandler):
                library.removeHandler(handler)
        library.propagate = True


def hydra_entry(config_name: str, task: Callable[[DictConfig], object]) -> Callable[[], None]:
    """A Hydra ``main`` for ``src/<script>.py`` whose config and job errors are one line.

    A plain run (no Hydra flag such as ``-m`` or ``--cfg``, no ``hydra.*`` override) composes the
    config once up front, so an unknown option or key is reported before Hydra would print its
    multi-line message; the job itself runs inside :func:`reported_as_one_line`.
    """
    import hydra

    from semdrive.config import conf_dir, load_config

    @hydra.main(config_path=str(conf_dir()), config_name=config_name, version_base="1.3")
    def _main(cfg: DictConfig) -> None:
        with reported_as_one_line():
            task(cfg)

    def main() -> None:
        args = sys.argv[1:]  # Hydra reads them too
        if not any(a.startswith("-") or a.startswith(("hydra.", "hydra/")) for a in args):
            logging.basicConfig(level=logging.INFO, format="%(name)s %(levelname)s: %(message)s")
            with reported_as_one_line():
                load_config(config_name, args, resolve=False)
        _main()

    return main
