import numpy as np
from numpy.typing import NDArray

#: float64 arrays; shapes are stated where they are used.
F64 = NDArray[np.float64]
