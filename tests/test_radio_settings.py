"""The radio's profile section: the ride-out window must fit inside the firmware's cut-off."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from groundstation.radio import RadioSettings
from groundstation.radio.settings import FIRMWARE_CUTOFF_S


def test_the_default_window_ends_before_the_firmware_cut_off():
    settings = RadioSettings()
    assert settings.link_timeout_s < settings.reconnect_window_s < FIRMWARE_CUTOFF_S


@pytest.mark.parametrize("window_s", [1.9, 2.0, 5.0, -0.1, math.nan, math.inf])
def test_a_window_beyond_the_cut_off_or_not_finite_is_refused(window_s):
    with pytest.raises(ValidationError, match="reconnect_window_s"):
        RadioSettings(reconnect_window_s=window_s)


def test_a_window_the_loss_is_not_even_seen_in_is_refused_naming_both_keys():
    with pytest.raises(ValidationError) as info:
        RadioSettings(reconnect_window_s=0.4, link_timeout_s=0.5)
    text = str(info.value)
    assert "radio.reconnect_window_s (0.4 s)" in text and "radio.link_timeout_s (0.5 s)" in text
    assert "or 0 to turn the ride-out off" in text


def test_zero_turns_the_ride_out_off():
    assert RadioSettings(reconnect_window_s=0).reconnect_window_s == 0
