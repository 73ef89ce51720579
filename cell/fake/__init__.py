"""A fake cell: the pipeline's hardware interfaces without physics (cell.fake.hardware)."""
from cell.fake.hardware import FakeArm, FakeCamera, FakeCell, FakeClock, FakeGripper, FakeTruth

__all__ = [
    "FakeCamera", "FakeArm", "FakeGripper", "FakeClock", "FakeTruth", "FakeCell",
]
