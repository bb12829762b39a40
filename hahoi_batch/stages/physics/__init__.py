"""Physics stage: simulated humanoid from the body shape (``mjcf``), object collision hulls
(``collision``), batched Newton environments (``env``), the residual PD controller (``ppo``) and
the stage function (``stage.project``)."""
