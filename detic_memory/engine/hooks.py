"""Training hooks beyond Detectron2's own."""
from detectron2.engine import HookBase

__all__ = ["ProgressBarHook", "FrozenBaseWarmupHook"]


class ProgressBarHook(HookBase):
    """A tqdm progress bar over the training iterations, showing the latest total loss."""

    def __init__(self, description: str = "train", leave: bool = True):
        self.description, self.leave = description, leave
        self._bar = None

    def before_train(self):
        from tqdm import tqdm

        self._bar = tqdm(total=self.trainer.max_iter, initial=self.trainer.start_iter, desc=self.description,
                         unit="it", leave=self.leave, dynamic_ncols=True)

    def after_step(self):
        history = self.trainer.storage.histories().get("total_loss")
        if history is not None:
            self._bar.set_postfix(loss=f"{history.latest():.3f}", refresh=False)
        self._bar.update(1)

    def after_train(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class FrozenBaseWarmupHook(HookBase):
    """``SOLVER.MEMORY_ONLY_ITERS``: for the first ``iterations`` steps only the memory layers learn.

    Before each of those steps every parameter group not marked ``memory_layer`` (see
    :func:`~detic_memory.engine.build_embodied_optimizer`) gets learning rate 0, so neither its gradient nor its
    weight decay moves it. Detectron2's LR scheduler sets every group's rate from its initial one after each step, so
    from step ``iterations`` on the schedule is exactly what it would have been.
    """

    def __init__(self, iterations: int):
        self.iterations = int(iterations)

    def before_train(self):
        groups = self.trainer.optimizer.param_groups
        if not any(g.get("memory_layer", False) for g in groups):
            raise ValueError(f"SOLVER.MEMORY_ONLY_ITERS={self.iterations} trains only the memory layers, and this "
                             "model has none (is memory on?)")

    def before_step(self):
        if self.trainer.iter < self.iterations:
            for group in self.trainer.optimizer.param_groups:
                if not group.get("memory_layer", False):
                    group["lr"] = 0.0
