"""Coverage, mean error and scatter of sigmas.sh's fits, in units of each fit's sd.

usage: python3 studies/observables/zscores.py OUT PREFIX [VARIANT ...] (standard library
only); fits are OUT/PREFIX-*/fit_VARIANT/fit.json, variants plain and bc by default.
"""
import glob
import json
import statistics as st
import sys

out,config=sys.argv[1],sys.argv[2]
for v in (sys.argv[3:] or ['plain','bc']):
    z={};cov={};chi=[]
    for f in sorted(glob.glob(f'{out}/{config}-*/fit_{v}/fit.json')):
        fit=json.load(open(f)); truth=json.load(open(f.rsplit('/',2)[0]+'/truth.json'))
        tv=dict(truth['parameters']); tv['striker.velocity']=truth['striker_velocity']
        chi.append(fit['reduced_chi_square'])
        for p in fit['parameters']:
            t=p['target']
            if t in tv:
                z.setdefault(t,[]).append((p['estimate']-tv[t])/p['sd']); cov[t]=cov.get(t,0)+(p['ci95'][0]<=tv[t]<=p['ci95'][1])
    print(config, v, 'n', len(chi), 'mean red chi2 %.2f'%st.mean(chi))
    for t in z: print('   %-45s cover95 %d/%d  mean z %+.2f ± %.2f  scatter %.2f'%(t,cov[t],len(z[t]),st.mean(z[t]),st.pstdev(z[t])/len(z[t])**.5,st.pstdev(z[t])))
