"""numpy arrays as a typed message field: dtype, shape and the raw bytes (base64 in JSON)."""
from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

ALLOWED_DTYPES = {
    "bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64",
    "float16", "float32", "float64",
}


class NDArray(BaseModel):
    """A C-contiguous little-endian array. Validation checks that the bytes fit dtype x shape."""

    model_config = ConfigDict(extra="forbid", ser_json_bytes="base64", val_json_bytes="base64")

    dtype: str = Field(description="numpy dtype name, little-endian")
    shape: list[int] = Field(description="array shape")
    data: bytes = Field(description="raw C-order bytes")

    @model_validator(mode="after")
    def _check_size(self) -> "NDArray":
        if self.dtype not in ALLOWED_DTYPES:
            raise ValueError(f"dtype {self.dtype!r} is not one of {sorted(ALLOWED_DTYPES)}")
        if any(d < 0 for d in self.shape):
            raise ValueError(f"negative dimension in shape {self.shape}")
        expected = int(np.prod(self.shape, dtype=np.int64)) * np.dtype(self.dtype).itemsize
        if expected != len(self.data):
            raise ValueError(f"{len(self.data)} bytes do not fit dtype {self.dtype} x shape {self.shape}")
        return self

    @classmethod
    def from_numpy(cls, array: Any) -> "NDArray":
        a = np.ascontiguousarray(array)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        return cls.model_construct(dtype=a.dtype.name, shape=list(a.shape), data=a.tobytes())

    def to_numpy(self) -> np.ndarray:
        return np.frombuffer(self.data, dtype=np.dtype(self.dtype).newbyteorder("<")).reshape(self.shape)
