"""scripts/instructions runs these under valgrind; here they must at least run."""

import pytest

from tracker.bench.instructions import WORKLOADS, prepare


@pytest.mark.parametrize("what", WORKLOADS)
def test_every_workload_runs(what):
    prepare(what, 1)()


def test_an_unknown_workload_is_refused():
    with pytest.raises(ValueError, match="detec"):
        prepare("detec", 1)
