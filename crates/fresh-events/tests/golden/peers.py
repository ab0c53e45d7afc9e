import numpy as np, struct, sys
D='/work/shared/data/events/'
def fnv(t,x,y,p):
    rec=np.zeros(len(t),dtype=[('t','<i8'),('x','<u2'),('y','<u2'),('p','u1')])
    rec['t']=t;rec['x']=x;rec['y']=y;rec['p']=p
    b=rec.tobytes()
    h=0xcbf29ce484222325
    for c in b:
        h^=c; h=(h*0x100000001b3)&0xFFFFFFFFFFFFFFFF
    return '%016x'%h
def evt3_standalone(name):
    d=open(D+name,'rb').read()
    i=0
    while d[i:i+1]==b'%':
        j=d.index(b'\n',i); line=d[i:j]; i=j+1
        if line==b'% end': break
    w=np.frombuffer(d[i:i+((len(d)-i)//2)*2],dtype='<u2')
    T=[];X=[];Y=[];P=[]
    started=False; base=0; cur=0; y=0; bx=0; pol=0; loops=0
    Max=((1<<12)-1)<<12; Loop=Max+(1<<12); Thr=10<<12
    for v in w.tolist():
        ty=v>>12
        if not started:
            if ty==8: base=(v&0xFFF)<<12; started=True
            else: continue
        if ty==2: T.append(cur);X.append(v&0x7FF);Y.append(y);P.append((v>>11)&1)
        elif ty==4 or ty==5:
            n=12 if ty==4 else 8; m=v&((1<<n)-1)
            for k in range(n):
                if m>>k&1: T.append(cur);X.append(bx+k);Y.append(y);P.append(pol)
            bx+=n
        elif ty==0: y=v&0x7FF
        elif ty==3: bx=v&0x7FF; pol=(v>>11)&1
        elif ty==8:
            nb=((v&0xFFF)<<12)+loops*Loop
            if base>nb and base-nb>=Max-Thr: nb+=Loop; loops+=1
            base=nb; cur=base
        elif ty==6: cur=base+(v&0xFFF)
    return fnv(T,X,Y,P), len(T)
for n in ['evt3_1280x720_a.raw','evt3_1280x720_b.raw']:
    print(n, *evt3_standalone(n), 'openeb-standalone-port')
import expelliarmus
for n,enc in [('evt2_640x480_a.raw','evt2'),('evt2_640x480_b.raw','evt2'),('dat_cd_a.dat','dat'),('dat_cd_b.dat','dat')]:
    a=expelliarmus.Wizard(encoding=enc).read(D+n)
    print(n, fnv(a['t'],a['x'],a['y'],a['p']), len(a), 'expelliarmus')
import dv_processing as dv
r=dv.io.MonoCameraRecording(D+'dvxplorer_320x240.aedat4')
ts=[];xs=[];ys=[];ps=[]
while True:
    b=r.getNextEventBatch()
    if b is None: break
    a=b.numpy()
    ts.append(a['timestamp']);xs.append(a['x']);ys.append(a['y']);ps.append(a['polarity'])
print('dvxplorer_320x240.aedat4', fnv(np.concatenate(ts),np.concatenate(xs),np.concatenate(ys),np.concatenate(ps)), sum(map(len,ts)), 'dv-processing')
