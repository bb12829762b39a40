from pathlib import Path

import pytest

from hahoi_batch.config import JobFileError, describe_defaults, dump_job, load_job

REPO = Path(__file__).resolve().parents[1]


def _job(tmp_path, text: str) -> Path:
    (tmp_path / "corpus").mkdir(exist_ok=True)
    p = tmp_path / "job.yaml"
    p.write_text(text)
    return p


def test_demo_and_cluster_jobs_load():
    job = load_job(REPO / "jobs" / "demo.yaml")
    assert job.shard_size == 4 and job.corpus.generate.sequences == 8
    assert Path(job.output).is_absolute()  # resolved against the job file
    assert "retries:" in dump_job(job)
    cluster = load_job(REPO / "jobs" / "cluster.yaml")
    assert cluster.ray.address == "auto"
    # the GPU physics trains sequences together, and batching does not change the cache key
    assert cluster.stages.physics.controller == "ppo" and cluster.stages.physics.batch_size == 8
    single = cluster.stages.physics.model_copy(update={"batch_size": 1})
    assert single.params_hash() == cluster.stages.physics.params_hash()


def test_defaults_are_documented():
    lines = describe_defaults()
    assert any(l.startswith("shard_size = 64") for l in lines)
    assert any(l.startswith("retries.max_attempts = 3") for l in lines)
    assert any(l.startswith("corpus.inputs = (required)") for l in lines)


@pytest.mark.parametrize(
    "text,message",
    [
        (
            "corpus: {inputs: [corpus]}\noutput: out\nshard_size: many\n",
            "shard_size: Input should be a valid integer",
        ),
        (
            "corpus: {inputs: [corpus]}\noutput: out\nstages: {synth: {fram: 3}}\n",
            "stages.synth.fram: unknown key",
        ),
        ("corpus: {inputs: [corpus]}\noutput: out\nbogus: 1\n", "bogus: unknown key"),
        ("output: out\n", "corpus: Field required"),
        ("corpus: {inputs: [corpus]}\noutput: corpus/out\n", "lies inside corpus input"),
        ("- just\n- a list\n", "expected a mapping"),
        ("corpus: {inputs: [corpus]\n", "not valid YAML"),
        (
            "corpus: {inputs: [corpus]}\noutput: out\nbody_model: {name: smplx}\n",
            "body_model.model_dir is required for 'smplx'",
        ),
        (
            "corpus: {inputs: [corpus]}\noutput: out\nbody_model: {name: smpl, model_dir: m}\n",
            "body_model.name: Input should be 'anny', 'smplx' or 'smplh'",
        ),
        (
            "corpus: {inputs: [corpus]}\noutput: out\nretries: {max_attempts: 0}\n",
            "retries.max_attempts: Input should be greater than or equal to 1",
        ),
    ],
)
def test_bad_job_files(tmp_path, text, message):
    with pytest.raises(JobFileError) as e:
        load_job(_job(tmp_path, text))
    assert message in str(e.value)
    assert str(tmp_path / "job.yaml") in str(e.value)


def test_body_model_dir_is_resolved_and_loaded(tmp_path, smplx_model_dir):
    job = load_job(_job(tmp_path, "corpus: {inputs: [corpus]}\noutput: out\nbody_model: {name: smplx, model_dir: models}\n"))
    assert job.body_model.model_dir == str(tmp_path / "models")  # against the job file's directory
    from hahoi_batch.runner.pipeline import SetupError, body_model

    with pytest.raises(SetupError, match="no smplx model"):
        body_model(job.body_model)  # nothing there yet
    job = job.model_copy(update={"body_model": job.body_model.model_copy(update={"model_dir": str(smplx_model_dir)})})
    body = body_model(job.body_model)
    assert body.name == "smplx" and len(body.joint_names) == 55 and len(body.shape_labels) == 10


def test_missing_job_file(tmp_path):
    with pytest.raises(JobFileError, match="job file not found"):
        load_job(tmp_path / "nope.yaml")


def test_yaml_is_safe_loaded(tmp_path):
    with pytest.raises(JobFileError, match="not valid YAML"):
        load_job(
            _job(tmp_path, "corpus: !!python/object/apply:os.system ['echo hi']\noutput: out\n")
        )
