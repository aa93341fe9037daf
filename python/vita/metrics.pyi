from ._vita import binvoc as binvoc
from ._vita import iqm as iqm
from ._vita import voc as voc
