"""Screen geometry: the display's framebuffer size and its physical pixel pitch."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ScreenGeometry(BaseModel):
    """A display's framebuffer in device pixels and how many pixels make a millimetre.

    Screen pixel (x, y) covers [x, x+1) × [y, y+1); the screen centre, the
    origin of the marker frame, lies at (width_px / 2, height_px / 2).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    width_px: int = Field(ge=16, le=16384)
    height_px: int = Field(ge=16, le=16384)
    px_per_mm: float = Field(ge=0.5, le=100.0)

    @property
    def width_mm(self) -> float:
        return self.width_px / self.px_per_mm

    @property
    def height_mm(self) -> float:
        return self.height_px / self.px_per_mm

    @property
    def size_mm(self) -> tuple[float, float]:
        return (self.width_mm, self.height_mm)
