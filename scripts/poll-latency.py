#!/usr/bin/env python3
"""Status-poll latency: 2000 keep-alive GET /v1/jobs/{id} while an IV job trains on one worker;
prints the median and p99. Usage:
    python3 scripts/poll-latency.py [path/to/ivnn]
"""
import sys
import subprocess, json, time, http.client, tempfile, shutil, statistics, signal, sys
D=tempfile.mkdtemp()
p=subprocess.Popen([sys.argv[1] if len(sys.argv) > 1 else "target/release/ivnn","--bind","127.0.0.1:0","--data-dir",D,"--workers","1"],stdout=subprocess.PIPE,stderr=subprocess.DEVNULL,text=True)
port=int(p.stdout.readline().strip().rsplit(":",1)[1])
c=http.client.HTTPConnection("127.0.0.1",port)
def req(m,path,body=None):
    c.request(m,path,json.dumps(body) if body is not None else None,{"content-type":"application/json"})
    r=c.getresponse(); return r.status, json.loads(r.read() or b"null")
st,ds=req("POST","/v1/simulations",{})
st,j=req("POST","/v1/jobs",{"dataset_id":ds["id"],"criterion":"iv","optimizer":{"max_iterations":100000,"ftol":0,"xtol":0,"gtol":0}})
time.sleep(1)
lat=[]
for i in range(2000):
    a=time.perf_counter(); st,_=req("GET","/v1/jobs/"+j["id"]); lat.append(time.perf_counter()-a); assert st==200
lat.sort()
print("polls",len(lat),"median %.3f ms p99 %.3f ms"%(1e3*statistics.median(lat),1e3*lat[int(.99*len(lat))]))
req("DELETE","/v1/jobs/"+j["id"])
p.send_signal(signal.SIGTERM); p.wait(); shutil.rmtree(D)
