"""The emulated drive serves exactly the vendor objects protocol.vendor declares."""

from __future__ import annotations

import pytest

from drive_emulator.dictionary import build_dictionary
from protocol.vendor import (GENERATOR_INDEX, LOG_INDEX, MAX_TORQUE_SPEC, PARAMETERS,
                             STAGING_INDEX, TEST_RUN_INDEX, TRACE_INDEX, VENDOR_ID,
                             GeneratorSub, LogSub, StagingSub, TestRunSub, TraceSub)


@pytest.mark.parametrize("index, subs", [(TEST_RUN_INDEX, TestRunSub), (LOG_INDEX, LogSub),
                                         (GENERATOR_INDEX, GeneratorSub), (TRACE_INDEX, TraceSub),
                                         (STAGING_INDEX, StagingSub)])
def test_dictionary_record_has_the_declared_subindices_and_no_other(index, subs):
    od = build_dictionary(1)
    served = {e.subindex for e in od.subentries(index)} - {0}
    assert served == {int(s) for s in subs}


def test_dictionary_parameters_have_the_declared_ranges_and_factory_values():
    od = build_dictionary(1)
    for spec in PARAMETERS + (MAX_TORQUE_SPEC,):
        entry = od.entry((spec.index, spec.subindex))
        assert (entry.min, entry.max, entry.default) == \
            (spec.min_raw, spec.max_raw, spec.default_raw), spec.name


def test_dictionary_identity_is_the_declared_vendor():
    assert build_dictionary(3).get((0x1018, 1)) == VENDOR_ID
