"""Network weights shipped with the package (package data): the files here and their licences (``LICENSE.*``)."""

from pathlib import Path

ESPNET_CITYSCAPES = Path(__file__).with_name("espnet_cityscapes.pth")
