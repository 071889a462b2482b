import time, sys
import ninb
from ninb import threads
from ninb.demo import demo_keyframes
from ninb.pipeline import InBetweener
import ninb.guidance.steps as st
pipe = InBetweener.from_pretrained("bandai-small")
keys = demo_keyframes(pipe); length = int(keys.frames.max()) + 1
seen, others = [], []
orig = threads.retune
real_other = threads.LoadProbe.other_cores
def oc(self):
    v = real_other(self); others.append(round(v, 2)); return v
threads.LoadProbe.other_cores = oc
def rt():
    n = orig(); seen.append(n); return n
st.retune = rt
pipe.inbetween(keys, length=length, n_samples=4, steps=100, seed=0)
for i in range(6):
    seen.clear(); others.clear(); t = time.perf_counter()
    pipe.inbetween(keys, length=length, n_samples=4, steps=100, seed=0)
    print(round(time.perf_counter() - t, 2), "".join(str(x) for x in seen), others, flush=True)
