"""Whole-network inference: torch.compile(fullgraph=True) of the forward, no host syncs in the
test-mode forward, and the CUDA-graph path (igevpp.compile_for_inference) giving the eager disparity."""

import pytest
import torch

import igevpp
from igevpp.models import RTIGEV
from igevpp.registry import MODELS as REGISTRY

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
MODELS = {name: spec.cls for name, spec in REGISTRY.items()}


def images(shape, seed=0, device="cpu"):
    generator = torch.Generator().manual_seed(seed)
    return tuple((torch.rand(shape, generator=generator) * 255).to(device) for _ in range(2))


@pytest.fixture(params=sorted(MODELS))
def eval_model(request):
    torch.manual_seed(0)
    return MODELS[request.param]().eval()


@pytest.mark.slow
def test_whole_forward_compiles_fullgraph(eval_model):
    """The network forward, our ops included, traces into one graph and gives the eager disparity."""
    image1, image2 = images((1, 3, 64, 96))
    with torch.no_grad():
        eager = eval_model(image1, image2, iters=2, test_mode=True)
        compiled = torch.compile(eval_model, fullgraph=True)(image1, image2, iters=2, test_mode=True)
    assert compiled.shape == eager.shape == (1, 1, 64, 96)
    torch.testing.assert_close(compiled, eager, rtol=1e-4, atol=1e-3)  # inductor's fused convolution epilogues


@pytest.mark.slow
def test_training_forward_and_backward_compile_fullgraph():
    """Training (RT-IGEV, train mode, all outputs, parameter gradients) under torch.compile(fullgraph=True),
    in float64 so that inductor's reordered sums cannot hide a wrong gradient."""
    torch.manual_seed(0)
    model = RTIGEV().double().train()
    image1, image2 = (image.double() for image in images((2, 3, 32, 64), seed=1))
    state = {k: v.clone() for k, v in model.state_dict().items()}

    def loss_and_grads(fn):
        model.load_state_dict(state)
        model.zero_grad()
        init_disp, preds = fn(image1, image2, iters=2)
        loss = init_disp.abs().mean() + sum(p.abs().mean() for p in preds)
        loss.backward()
        return loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}

    eager_loss, eager_grads = loss_and_grads(model)
    compiled_loss, compiled_grads = loss_and_grads(torch.compile(model, fullgraph=True))
    torch.testing.assert_close(compiled_loss, eager_loss, rtol=1e-10, atol=1e-12)
    assert compiled_grads.keys() == eager_grads.keys()
    scale = max(grad.abs().max().item() for grad in eager_grads.values())  # some gradients are 0 up to rounding
    for name, grad in eager_grads.items():
        assert (compiled_grads[name] - grad).abs().max().item() <= 1e-9 * scale, name


def test_compile_for_inference_rejects_a_cpu_model():
    with pytest.raises(ValueError, match="CUDA graphs need the model on a CUDA device"):
        igevpp.compile_for_inference(RTIGEV().eval(), (1, 3, 64, 96), iters=2)


@needs_cuda
@pytest.mark.parametrize("corr_mode", ["stored", "features"])
def test_test_mode_forward_has_no_host_syncs(eval_model, corr_mode):
    """Every op of the inference forward (ours, cuDNN's, autocast's) under sync-debug "error"."""
    if isinstance(eval_model, RTIGEV) and corr_mode == "features":
        pytest.skip("RT-IGEV has no all-pairs correlation")
    model = eval_model.cuda()
    if hasattr(model, "corr_mode"):  # IGEV++, IGEV-Stereo
        model.corr_mode = corr_mode
    image1, image2 = images((1, 3, 64, 96), device="cuda")
    with torch.no_grad():
        model(image1, image2, iters=2, test_mode=True)  # first calls may load cuDNN / cuBLAS handles
        torch.cuda.synchronize()
        torch.cuda.set_sync_debug_mode("error")
        try:
            disparity = model(image1, image2, iters=2, test_mode=True)
        finally:
            torch.cuda.set_sync_debug_mode("default")
    assert torch.isfinite(disparity).all()


@pytest.fixture
def deterministic_cudnn():
    """cuDNN's default convolution algorithms are not deterministic: two eager IGEV++ forwards differ by
    ~3e-5 px (H100, 3 iterations) and the GRU iterations can grow that to 1e-2. With deterministic
    algorithms the same kernels on the same data give the same bits, captured or not."""
    previous = torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark
    torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
    yield
    torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = previous


@needs_cuda
def test_captured_inference_equals_eager(eval_model, deterministic_cudnn):
    """The replayed graph runs exactly the eager forward's kernels: bitwise the same disparity."""
    model = eval_model.cuda()
    shape = (1, 3, 64, 128)
    run = igevpp.compile_for_inference(model, shape, iters=3)
    for seed in (1, 2):  # a second call with new images: the graph reads its input buffers anew
        image1, image2 = images(shape, seed=seed, device="cuda")
        with torch.no_grad():
            eager = model(image1, image2, iters=3, test_mode=True)
        torch.testing.assert_close(run(image1, image2), eager, rtol=0, atol=0)
    with pytest.raises(ValueError, match="captured for"):
        run(*images((1, 3, 64, 96), device="cuda"))


@needs_cuda
def test_compile_reduce_overhead_equals_eager():
    torch.manual_seed(0)
    model = RTIGEV().cuda().eval()
    image1, image2 = images((1, 3, 64, 128), device="cuda")
    compiled = torch.compile(model, mode="reduce-overhead", fullgraph=True)
    with torch.no_grad():
        eager = model(image1, image2, iters=3, test_mode=True)
        for _ in range(3):  # the graph is recorded after warm-up calls
            result = compiled(image1, image2, iters=3, test_mode=True).clone()
    torch.testing.assert_close(result, eager, rtol=1e-4, atol=1e-3)


@needs_cuda
def test_captured_inference_under_autocast_equals_eager():
    """The official mixed precision (bf16 autocast) inside the captured graph: its weight casts replay too."""
    torch.manual_seed(0)
    model = RTIGEV(mixed_precision=True, precision_dtype="bfloat16").cuda().eval()
    shape = (1, 3, 64, 128)
    run = igevpp.compile_for_inference(model, shape, iters=2)
    image1, image2 = images(shape, seed=3, device="cuda")
    with torch.no_grad():
        eager = model(image1, image2, iters=2, test_mode=True)
    torch.testing.assert_close(run(image1, image2), eager, rtol=1e-4, atol=1e-3)


@pytest.mark.slow
def test_bench_compiled_network_row_equals_eager():
    """`igev bench`'s torch.compile network row runs the compiled network (fullgraph, after its compiling and
    recording calls) and times the eager disparity, a fresh tensor per call."""
    from igevpp.bench import ModelCase

    case = ModelCase("small", "rt-igev", 1, 64, 96, 2, mode="torch.compile")
    assert case.captured and case.describe().endswith(", torch.compile")
    torch._dynamo.reset()
    run = case.runner("native", False, "cpu")
    first, second = run(), run()
    assert first.data_ptr() != second.data_ptr()
    eager = ModelCase("small", "rt-igev", 1, 64, 96, 2).runner("native", False, "cpu")()
    torch.testing.assert_close(first, eager, rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="mode must be one of"):
        ModelCase("small", "rt-igev", 1, 64, 96, 2, mode="graph")
    torch._dynamo.reset()
