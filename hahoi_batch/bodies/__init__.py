"""Body models behind one interface (``base.BodyModel``): Anny by default, SMPL-X / SMPL-H from
the user's model files."""

from __future__ import annotations

import functools

from hahoi_batch.bodies.base import BodyModel, FitRig, PosedBody, RestBody

__all__ = ["BodyModel", "FitRig", "PosedBody", "RestBody", "load_body", "BODY_MODELS"]

BODY_MODELS = ("anny", "smplx", "smplh")


@functools.cache
def load_body(name: str = "anny", model_dir: str | None = None, gender: str = "neutral",
              num_betas: int = 10) -> BodyModel:
    """The named body model, loaded once per process (construction is costly).

    anny: the ``anny`` package's model (``model_dir`` unused). smplx / smplh: the model file under
    ``model_dir`` (``bodies.smplx_body.SmplxBody.load``), of ``gender`` with ``num_betas`` shape
    parameters; the files are licensed by their authors and never downloaded here.
    """
    if name == "anny":
        from hahoi_batch.bodies.anny import AnnyBody

        return AnnyBody.load()
    if name in ("smplx", "smplh"):
        if not model_dir:
            raise ValueError(f"body model {name!r} needs model_dir: the folder holding the "
                             f"{name.upper()}_<GENDER>.npz model files (from https://smpl-x.is.tue.mpg.de "
                             "or https://mano.is.tue.mpg.de, under their licence)")
        from hahoi_batch.bodies.smplx_body import SmplxBody

        return SmplxBody.load(model_dir, kind=name, gender=gender, num_betas=num_betas)
    raise ValueError(f"unknown body model {name!r}; available: {', '.join(BODY_MODELS)}")
