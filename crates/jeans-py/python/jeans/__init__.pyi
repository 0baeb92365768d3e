from . import pytreegrav as pytreegrav
from ._jeans import KERNELS as KERNELS
from ._jeans import __version__ as __version__
from ._jeans import density as density
from ._jeans import gravity as gravity
from ._jeans import gravity_direct as gravity_direct
from ._jeans import neighbours as neighbours
from ._jeans import smooth as smooth
