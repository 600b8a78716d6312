"""config: one field validator with one set of limits for enhancer, node and front-end."""

import dataclasses

import pytest
from sparse_enhance import config
from sparse_enhance.config import check_field, MAX_BLOCK, MAX_SWEEPS
from sparse_enhance.core.frontend import FrontEndConfig
from sparse_enhance.errors import ConfigError
from sparse_enhance.pipeline.enhancer_config import EnhancerConfig


def _accepts(config_class, name, value):
    try:
        check_field(config_class, name, value)
    except ConfigError:
        return False
    return True


@pytest.mark.parametrize('name, values', [('num_sweeps', range(-1, MAX_SWEEPS + 3)),
                                          ('block_size', range(-1, MAX_BLOCK + 4))])
def test_enhancer_and_front_end_agree_on_the_limits(name, values):
    for value in values:
        verdict = _accepts(EnhancerConfig, name, value)
        assert verdict == _accepts(FrontEndConfig, name, value), (name, value)
        if name == 'block_size':
            assert verdict == (1 <= value <= MAX_BLOCK and value % 2 == 1)
        else:
            assert verdict == (1 <= value <= MAX_SWEEPS)


def test_front_end_config_and_its_setters_use_the_validator():
    with pytest.raises(ConfigError, match=f'num_sweeps must be an integer in 1..{MAX_SWEEPS}'):
        FrontEndConfig(num_sweeps=MAX_SWEEPS + 1)
    with pytest.raises(ConfigError, match='block_size must be an odd integer'):
        FrontEndConfig(block_size=4)
    with pytest.raises(ConfigError, match='threads must be an integer'):
        FrontEndConfig(threads=1.5)
    with pytest.raises(ConfigError, match='confidence must be one of none, sweeps'):
        FrontEndConfig(confidence='maybe')
    with pytest.raises(ConfigError, match=r'min_depth_m must be in \[0.01, 10.0\]'):
        FrontEndConfig(min_depth_m=0.0)
    assert FrontEndConfig(frustum_margin=0).frustum_margin == 0   # an int is a number


def test_wrong_types_and_unknown_fields():
    with pytest.raises(ConfigError, match='must be a bool'):
        check_field(EnhancerConfig, 'debug', 1)
    with pytest.raises(ConfigError, match='must be an integer'):
        check_field(EnhancerConfig, 'num_sweeps', True)
    with pytest.raises(ConfigError, match='must be a string'):
        check_field(EnhancerConfig, 'task', 3)
    with pytest.raises(ConfigError, match="unknown option 'nope' of EnhancerConfig"):
        check_field(EnhancerConfig, 'nope', 1)


def test_block_size_defaults_are_written_once():
    defaults = {task: EnhancerConfig.for_task(task).block_size
                for task in config.DEFAULT_BLOCK_SIZE}
    assert defaults == config.DEFAULT_BLOCK_SIZE == {'sr': 3, 'deblur': 7, 'denoise': 7}
    assert FrontEndConfig().block_size == EnhancerConfig().block_size == defaults['sr']
    field = {f.name: f for f in dataclasses.fields(EnhancerConfig)}['block_size']
    assert field.metadata['int_range'] == (1, MAX_BLOCK, 2)


def test_the_task_list_is_one_object():
    from sparse_enhance import nets
    from sparse_enhance.data import degrade
    from sparse_enhance.tools import live_eval
    assert config.TASKS == ('sr', 'deblur', 'denoise')
    assert nets.TASKS is degrade.TASKS is live_eval.TASKS is config.TASKS
    assert tuple(nets.TASK_ARCH) == config.TASKS
    task = {f.name: f for f in dataclasses.fields(EnhancerConfig)}['task']
    assert task.metadata['choices'] == config.TASKS
