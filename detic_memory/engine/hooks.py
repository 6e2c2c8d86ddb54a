"""Training hooks beyond Detectron2's own."""
from detectron2.engine import HookBase

__all__ = ["ProgressBarHook"]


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
