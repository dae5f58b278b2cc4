import dataclasses

import pytest
from pydantic import BaseModel, ConfigDict

from dexdash.api.schemas import EpisodeEventPublic, JobEventPublic, ProgressPublic
from dexdash.api.schemas.mirror import mirrors
from dexdash.jobs.feed import EpisodeChange, JobChange
from dexdash.jobs.records import JobProgress


def test_a_public_model_has_its_records_fields_and_the_properties_it_names():
    names = [f.name for f in dataclasses.fields(JobProgress)]
    assert list(ProgressPublic.model_fields) == [*names, "finished"]
    assert list(JobEventPublic.model_fields) == [f.name for f in dataclasses.fields(JobChange)]
    assert "label" not in EpisodeEventPublic.model_fields
    assert EpisodeEventPublic.model_fields["verdict"].annotation == bool | None


def test_it_reads_the_record_and_its_nested_record():
    progress = JobProgress(4, 1, 1, 1, 1, 0, 1)
    change = JobChange("j", "running", None, progress)
    public = JobEventPublic.model_validate(change, from_attributes=True).model_dump()
    assert public["progress"] == {**dataclasses.asdict(progress), "finished": 2}
    episode = EpisodeChange("j", 0, "completed", 1, "w", True, False, "operator")
    public = EpisodeEventPublic.model_validate(episode, from_attributes=True).model_dump()
    assert public["verdict"] is False and public["success"] is True


def test_a_name_the_record_lacks_is_refused_naming_its_fields():
    with pytest.raises(TypeError, match=r"JobProgress has no field or property 'total'.*queued"):

        @mirrors(JobProgress, also=("total",))
        class Wrong(BaseModel):
            model_config = ConfigDict(from_attributes=True)
