import json, sys
for f in sys.argv[1:]:
    d = json.load(open(f))
    for s, ms in d["settings"].items():
        for m, r in ms.items():
            g = lambda k, sc=1.0: (f"{r[k]['mean']*sc:.2f}" if k in r and r[k] is not None and isinstance(r[k], dict) else "-")
            sp = f"{r['spread_ratio']['mean']:.2f} [{r['spread_ratio_lo']['mean']:.2f},{r['spread_ratio_hi']['mean']:.2f}]" if 'spread_ratio' in r else '-'
            print(f"{f.split('/')[-1]:40s} {s:10s} {m:6s} keys {g('keyframe_error',100)} loco {g('keyframe_error_locomotion',100)} FID {g('fid')} KID {g('kid')} jerk {g('mean_jerk')} spread {sp}")
