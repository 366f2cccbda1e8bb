"""``igev train --pretrained-backbone timm|PATH`` (igevpp.pretrained in igevpp.training.loop): a saved timm
``mobilenetv2_100`` state dict (made from the recorded timm layout, tests/data/timm_mobilenetv2_100.pt, as
tests/test_pretrained_backbone.py makes it) is what the run trains from; without it or --restore-ckpt the
run warns; unusable values end the run with one error line naming the option."""

import importlib.util
import sys

import pytest
import torch

from helpers import TINY_TRAIN, one_thread, parse_train  # noqa: F401 (one_thread: a fixture)
from igevpp import RANDOM_BACKBONE_WARNING, cli
from igevpp.training import run_train
from test_pretrained_backbone import DECODER, FIXTURE, UNUSED, timm_state

pytestmark = pytest.mark.usefixtures("one_thread")

RUN = ["train", *TINY_TRAIN, "--batch-size", "1", "--num-steps", "2", "--log-every", "1", "--save-every", "1"]


@pytest.fixture(scope="module")
def saved_backbone(tmp_path_factory):
    """A timm ``mobilenetv2_100`` classifier state dict saved with torch.save, and what it holds."""
    state = timm_state(torch.load(FIXTURE, weights_only=True))
    path = tmp_path_factory.mktemp("timm") / "mobilenetv2_100.pth"
    torch.save(state, path)
    return str(path), state


def test_a_saved_state_dict_is_what_training_starts_from(tmp_path, capsys, saved_backbone):
    path, state = saved_backbone
    assert cli.main(RUN + ["--pretrained-backbone", path, "--logdir", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert RANDOM_BACKBONE_WARNING not in captured.err
    unused = sum(key.startswith(UNUSED) for key in state)
    assert (f"igev train: backbone: 288 tensors from {path} ({unused} of its entries unused: timm's classifier head "
            f"and the stages the network does not build)") in captured.out

    first = torch.load(tmp_path / "1_rt-igev-stereo.pth", weights_only=True)  # after one step
    ours = [(k, v) for k, v in first.items() if k.startswith("module.feature.")
            and not k[len("module.feature."):].startswith(DECODER)]
    theirs = [(k, v) for k, v in state.items() if not k.startswith(UNUSED)]  # in network order, as timm's
    assert [tuple(v.shape) for _, v in ours] == [tuple(v.shape) for _, v in theirs]
    # one AdamW step (lr 2e-4 / 25, OneCycleLR's first; weight decay 1e-5) moves a weight by at most
    # lr * (1 + wd * |w|): Adam's first update is lr * g / (|g| + eps). Frozen BatchNorm (the official
    # freeze_bn) keeps the running statistics and counts exactly.
    lr, wd = 2e-4 / 25, 1e-5
    for (key, got), (name, want) in zip(ours, theirs):
        if name.endswith(("running_mean", "running_var", "num_batches_tracked")):
            assert torch.equal(got, want), key
        else:
            bound = lr * (1 + wd * want.abs()) + 2 * torch.finfo(torch.float32).eps * want.abs()
            assert ((got - want).abs() <= bound).all(), key


def test_the_run_warns_without_pretrained_weights(tmp_path, capsys):
    assert cli.main(RUN + ["--num-steps", "1", "--logdir", str(tmp_path / "random")]) == 0
    assert RANDOM_BACKBONE_WARNING in capsys.readouterr().err
    restore = str(tmp_path / "random" / "rt-igev-stereo.pth")
    assert cli.main(RUN + ["--num-steps", "1", "--restore-ckpt", restore, "--logdir", str(tmp_path / "b")]) == 0
    assert RANDOM_BACKBONE_WARNING not in capsys.readouterr().err


def test_unusable_values_give_one_error_line(tmp_path, capsys, monkeypatch, saved_backbone):
    def error(*options, one_line=True):
        assert run_train(parse_train(*TINY_TRAIN, *options, "--logdir", str(tmp_path))) == 2
        err = capsys.readouterr().err
        assert err.startswith("igev train: error: ") and (err.count("\n") == 1) == one_line, err
        return err

    missing = str(tmp_path / "absent.pth")
    assert error("--pretrained-backbone", missing).startswith(f"igev train: error: --pretrained-backbone {missing}: "
                                                              f"pretrained backbone: spec must be 'timm' or the path")
    garbage = str(tmp_path / "garbage.pth")
    (tmp_path / "garbage.pth").write_bytes(b"not a torch.save file")
    assert error("--pretrained-backbone", garbage) == (
        f"igev train: error: --pretrained-backbone {garbage}: {garbage} is not a PyTorch checkpoint (a torch.save "
        f".pth file): it is a text file (first line 'not a torch.save file')\n")
    (tmp_path / "empty.pth").write_bytes(b"")
    assert error("--pretrained-backbone", str(tmp_path / "empty.pth")).endswith("it is an empty file\n")
    if importlib.util.find_spec("safetensors") is not None:
        bad = str(tmp_path / "garbage.safetensors")
        (tmp_path / "garbage.safetensors").write_bytes(b"not a safetensors file")
        assert error("--pretrained-backbone", bad).startswith(  # then safetensors' own reason
            f"igev train: error: --pretrained-backbone {bad}: {bad} is not a safetensors file: SafetensorError: ")
    whole = str(tmp_path / "network.pth")
    torch.save(torch.nn.Linear(2, 2).state_dict(), whole)  # a state dict, not timm's mobilenetv2_100
    mismatch = error("--pretrained-backbone", whole, one_line=False)  # the mismatch's list of names follows
    assert mismatch.startswith(f"igev train: error: --pretrained-backbone {whole}: load_pretrained_backbone(")
    assert "288 missing from the checkpoint" in mismatch and "2 unexpected in the checkpoint" in mismatch
    monkeypatch.setitem(sys.modules, "timm", None)  # as without timm installed
    assert "--pretrained-backbone timm: pretrained backbone 'timm' needs the timm package" in \
        error("--pretrained-backbone", "timm")
    assert "--pretrained-backbone and --restore-ckpt" in error("--pretrained-backbone", saved_backbone[0],
                                                               "--restore-ckpt", whole)
