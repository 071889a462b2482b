"""``ninb package --cfg METHOD=SCALE``: the model card's per-method CFG scales."""

import pytest

from ninb.errors import NinbError
from ninb.train.package import parse_cfg


def test_cfg_items_become_the_cards_method_scales():
    assert parse_cfg(None) == {}
    assert parse_cfg(["img=0.8", "none=1.5", "img=0.7"]) == {"img": 0.7, "none": 1.5}


@pytest.mark.parametrize("item", ["img", "img=", "img=x", "imgg=0.8", "img=-1", "img=nan", "img=1e9", "=0.8"])
def test_bad_cfg_items_name_the_item(item):
    with pytest.raises(NinbError, match=f"--cfg {item}"):
        parse_cfg([item])
